# Package config of the generated solver panda_sphere_k5 (find_package(panda_sphere_k5)).
include("${CMAKE_CURRENT_LIST_DIR}/panda_sphere_k5Targets.cmake")
