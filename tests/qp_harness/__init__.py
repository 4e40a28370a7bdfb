"""ctypes harness for the stage-wise QP solver in codegen/runtime/ocp_qp.c."""
