// Signed distance between two convex shapes via coal, exposed through CasADi's external C API so
// that generated solvers (and casadi.external from Python) can call it like any codegen'd function.
//
//   csqp_coal_distance(pair_index, pose_a[12], pose_b[12]) -> d
//   jac_csqp_coal_distance(pair_index, pose_a, pose_b, out_d)
//       -> (jac_d_pair_index [structurally zero], jac_d_pose_a [1x12], jac_d_pose_b [1x12])
//   csqp_coal_distance_gradient(pair_index, pose_a, pose_b) -> (d, dd_dpose_a [1x12])
//       value and gradient from one coal query (what a QP node function needs)
//   csqp_coal_counters(&retries, &failures, &last_failed_pair)
//       this thread's running counts of queries answered only at a looser tolerance and of
//       queries without an answer, and the pair index of the last of those (-1: none yet)
//
// A query coal does not answer (no convergence, an exception, inconsistent witness data) is
// retried at each looser (GJK, EPA) tolerance of CSQP_TOLERANCE_LADDER (csqp.geometry.coal_callback
// .TOLERANCE_LADDER) before the call fails.
//
// A pose is position (3) then the rotation matrix, column-major (9). With n the unit normal from A
// to B and l = R^T (w - p) the witness point in the shape's frame, dd/dp_b = n, dd/dR_b[i,j] =
// n_i l_b[j], and the opposite signs for A (same as csqp/geometry/coal_callback.py).
//
// Re-entrant: the shape table is built once (thread-safe function-local static) from the generated
// coal_shapes.h; the only other state is per-thread solver scratch (see solvers()). After the first
// call on a thread, closed-form pairs (capsule/sphere/capsule-capsule, cylinder-sphere) do not
// allocate. GJK/EPA pairs (box, ellipsoid, convex mesh) still make 2-3 small allocations per call
// inside coal: its release-mode COAL_ASSERT constructs the exception object (and message string)
// even when the check passes. Avoiding that would need a patched coal.
// Errors (bad pair index, non-finite input or result, coal exceptions) return 1, never abort.

#include <cmath>
#include <memory>
#include <stdexcept>
#include <vector>

#include <coal/collision_data.h>
#include <coal/distance.h>
#include <coal/shape/geometric_shapes.h>

typedef long long int casadi_int;  // matches CasADi's generated code default
typedef double casadi_real;

namespace {

enum ShapeKind { CSQP_SPHERE, CSQP_CAPSULE, CSQP_CYLINDER, CSQP_BOX, CSQP_ELLIPSOID, CSQP_CONVEX };

struct ShapeSpec {
  ShapeKind kind;
  double dims[3];          // radius | radius, length | radius, length | edges | radii
  const double* vertices;  // CSQP_CONVEX only: n_vertices x 3, row-major
  unsigned int n_vertices;
};

#include "coal_shapes.h"  // CSQP_TOLERANCE_LADDER, CSQP_CONSISTENCY_TOLERANCE, csqp_shape_table[][2]

constexpr double kLadder[][2] = CSQP_TOLERANCE_LADDER;  // {gjk, epa} per rung, strictest first
constexpr int kRungs = sizeof(kLadder) / sizeof(kLadder[0]);

constexpr casadi_int kNumPairs = sizeof(csqp_shape_table) / sizeof(csqp_shape_table[0]);

std::shared_ptr<coal::CollisionGeometry> make_geometry(const ShapeSpec& s) {
  switch (s.kind) {
    case CSQP_SPHERE: return std::make_shared<coal::Sphere>(s.dims[0]);
    case CSQP_CAPSULE: return std::make_shared<coal::Capsule>(s.dims[0], s.dims[1]);
    case CSQP_CYLINDER: return std::make_shared<coal::Cylinder>(s.dims[0], s.dims[1]);
    case CSQP_BOX: return std::make_shared<coal::Box>(s.dims[0], s.dims[1], s.dims[2]);
    case CSQP_ELLIPSOID: return std::make_shared<coal::Ellipsoid>(s.dims[0], s.dims[1], s.dims[2]);
    case CSQP_CONVEX: {
      auto points = std::make_shared<std::vector<coal::Vec3s>>();
      for (unsigned int k = 0; k < s.n_vertices; ++k)
        points->emplace_back(s.vertices[3 * k], s.vertices[3 * k + 1], s.vertices[3 * k + 2]);
      return std::shared_ptr<coal::CollisionGeometry>(
          coal::ConvexBase::convexHull(points, s.n_vertices, false, nullptr));
    }
  }
  return nullptr;
}

struct Table {
  std::vector<std::shared_ptr<coal::CollisionGeometry>> geometry;  // 2 per pair
  coal::DistanceRequest requests[kRungs];                           // one per rung of the ladder
  Table() {
    for (casadi_int i = 0; i < kNumPairs; ++i)
      for (int k = 0; k < 2; ++k) {
        geometry.push_back(make_geometry(csqp_shape_table[i][k]));
        if (!geometry.back()) throw std::invalid_argument("unknown shape kind");
      }
    for (int r = 0; r < kRungs; ++r) {
      requests[r].enable_signed_distance = true;
      requests[r].gjk_initial_guess = coal::GJKInitialGuess::DefaultGuess;  // no warm start from earlier calls
      requests[r].gjk_tolerance = kLadder[r][0];
      requests[r].epa_tolerance = kLadder[r][1];
    }
  }
};

// Per-thread diagnostics (csqp_coal_counters): a solve runs on one thread, so the difference of
// two readings around it is that solve's.
struct Counters {
  int retries = 0, failures = 0, last_failed_pair = -1;
};
thread_local Counters counters;

const Table& table() {
  static const Table t;  // built on first use; a throwing constructor is retried next call
  return t;
}

coal::Transform3s to_transform(const casadi_real* pose) {
  coal::Matrix3s R;
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 3; ++i) R(i, j) = pose[3 + i + 3 * j];
  return coal::Transform3s(R, coal::Vec3s(pose[0], pose[1], pose[2]));
}

// One ComputeDistance per pair and thread. Each owns a GJKSolver whose EPA and support-function
// storage is then allocated on first use instead of on every call (coal::distance builds a fresh
// solver per call), and no two threads share a solver. With GJK warm starts disabled (see Table)
// the cached solvers carry no state from one call to the next that could change a result.
std::vector<coal::ComputeDistance>& solvers(const Table& t) {
  thread_local std::vector<coal::ComputeDistance> per_pair = [&t] {
    std::vector<coal::ComputeDistance> v;
    v.reserve(kNumPairs);
    for (casadi_int i = 0; i < kNumPairs; ++i)
      v.emplace_back(t.geometry[2 * i].get(), t.geometry[2 * i + 1].get());
    return v;
  }();
  return per_pair;
}

// w_b - w_a = d n must hold; this also rejects coal's "no answer" (+-DBL_MAX distance, NaN witness
// points), as every comparison with NaN is false.
bool answered(const coal::DistanceResult& result) {
  const coal::Vec3s gap = result.nearest_points[1] - result.nearest_points[0];
  return std::abs(result.normal.squaredNorm() - 1.0) < 1e-6 &&
         std::abs(result.normal.dot(gap) - result.min_distance) < CSQP_CONSISTENCY_TOLERANCE;
}

// Runs the query for arg = (pair_index, pose_a, pose_b) down the tolerance ladder; false on an
// unusable input, or when no rung gives an answer (counted).
bool query(const casadi_real** arg, coal::DistanceResult& result) {
  if (!arg[1] || !arg[2]) return false;  // a structurally zero pose has no rotation
  const casadi_real index = arg[0] ? arg[0][0] : 0.0;
  if (!(index >= 0 && index < kNumPairs && index == std::floor(index))) return false;
  for (int k = 0; k < 12; ++k)
    if (!std::isfinite(arg[1][k]) || !std::isfinite(arg[2][k])) return false;
  const coal::Transform3s tf_a = to_transform(arg[1]), tf_b = to_transform(arg[2]);
  for (int rung = 0; rung < kRungs; ++rung) {
    result.clear();  // coal only keeps a result that beats the stored minimum
    try {
      const Table& t = table();
      solvers(t)[static_cast<std::size_t>(index)](tf_a, tf_b, t.requests[rung], result);
    } catch (...) {  // coal reports internal inconsistencies with exceptions; never cross into C
      continue;
    }
    if (answered(result)) {
      counters.retries += rung > 0;
      return true;
    }
  }
  ++counters.failures;
  counters.last_failed_pair = static_cast<int>(index);
  return false;
}

// dd/dpose of one side (sign -1 for A, +1 for B) into jac[12], from the query's witness data.
void pose_gradient(const coal::DistanceResult& result, const casadi_real* pose, int side, casadi_real* jac) {
  const coal::Vec3s& n = result.normal;
  const double sign = side == 0 ? -1.0 : 1.0;
  const coal::Vec3s rel = result.nearest_points[side] - coal::Vec3s(pose[0], pose[1], pose[2]);
  for (int i = 0; i < 3; ++i) jac[i] = sign * n[i];
  for (int j = 0; j < 3; ++j) {
    // l[j] = (R^T rel)[j] = column j of R dotted with rel
    const double l = pose[3 + 3 * j] * rel[0] + pose[4 + 3 * j] * rel[1] + pose[5 + 3 * j] * rel[2];
    for (int i = 0; i < 3; ++i) jac[3 + i + 3 * j] = sign * n[i] * l;
  }
}

const casadi_int kScalar[3] = {1, 1, 1};             // dense 1x1
const casadi_int kPose[3] = {12, 1, 1};              // dense 12x1
const casadi_int kRow[3] = {1, 12, 1};               // dense 1x12
const casadi_int kEmptyScalar[4] = {1, 1, 0, 0};     // 1x1, no nonzeros

}  // namespace

#ifdef CSQP_EXTERNAL_HIDDEN  // compiled into a generated solver: the entry points stay inside its library
#define CSQP_EXPORT extern "C" __attribute__((visibility("hidden")))
#else
#define CSQP_EXPORT extern "C" __attribute__((visibility("default")))
#endif

CSQP_EXPORT int csqp_coal_distance(const casadi_real** arg, casadi_real** res, casadi_int*,
                                   casadi_real*, int) {
  coal::DistanceResult result;
  if (!query(arg, result)) return 1;
  if (res[0]) res[0][0] = result.min_distance;
  return 0;
}

CSQP_EXPORT casadi_int csqp_coal_distance_n_in(void) { return 3; }
CSQP_EXPORT casadi_int csqp_coal_distance_n_out(void) { return 1; }

CSQP_EXPORT const char* csqp_coal_distance_name_in(casadi_int i) {
  static const char* const names[] = {"pair_index", "pose_a", "pose_b"};
  return i >= 0 && i < 3 ? names[i] : nullptr;
}

CSQP_EXPORT const char* csqp_coal_distance_name_out(casadi_int i) { return i == 0 ? "d" : nullptr; }

CSQP_EXPORT const casadi_int* csqp_coal_distance_sparsity_in(casadi_int i) {
  return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : nullptr;
}

CSQP_EXPORT const casadi_int* csqp_coal_distance_sparsity_out(casadi_int i) {
  return i == 0 ? kScalar : nullptr;
}

CSQP_EXPORT int csqp_coal_distance_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,
                                        casadi_int* sz_w) {
  *sz_arg = 3, *sz_res = 1, *sz_iw = 0, *sz_w = 0;
  return 0;
}

CSQP_EXPORT int jac_csqp_coal_distance(const casadi_real** arg, casadi_real** res, casadi_int*,
                                       casadi_real*, int) {
  coal::DistanceResult result;
  if (!query(arg, result)) return 1;
  for (int side = 0; side < 2; ++side)
    if (res[1 + side]) pose_gradient(result, arg[1 + side], side, res[1 + side]);
  return 0;
}

CSQP_EXPORT casadi_int jac_csqp_coal_distance_n_in(void) { return 4; }
CSQP_EXPORT casadi_int jac_csqp_coal_distance_n_out(void) { return 3; }

CSQP_EXPORT const char* jac_csqp_coal_distance_name_in(casadi_int i) {
  static const char* const names[] = {"pair_index", "pose_a", "pose_b", "out_d"};
  return i >= 0 && i < 4 ? names[i] : nullptr;
}

CSQP_EXPORT const char* jac_csqp_coal_distance_name_out(casadi_int i) {
  static const char* const names[] = {"jac_d_pair_index", "jac_d_pose_a", "jac_d_pose_b"};
  return i >= 0 && i < 3 ? names[i] : nullptr;
}

CSQP_EXPORT const casadi_int* jac_csqp_coal_distance_sparsity_in(casadi_int i) {
  // The nominal output is not needed, so it is declared without nonzeros.
  return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : i == 3 ? kEmptyScalar : nullptr;
}

CSQP_EXPORT const casadi_int* jac_csqp_coal_distance_sparsity_out(casadi_int i) {
  return i == 0 ? kEmptyScalar : (i == 1 || i == 2) ? kRow : nullptr;
}

CSQP_EXPORT int jac_csqp_coal_distance_work(casadi_int* sz_arg, casadi_int* sz_res,
                                            casadi_int* sz_iw, casadi_int* sz_w) {
  *sz_arg = 4, *sz_res = 3, *sz_iw = 0, *sz_w = 0;
  return 0;
}

CSQP_EXPORT int csqp_coal_distance_gradient(const casadi_real** arg, casadi_real** res, casadi_int*,
                                            casadi_real*, int) {
  coal::DistanceResult result;
  if (!query(arg, result)) return 1;
  if (res[0]) res[0][0] = result.min_distance;
  if (res[1]) pose_gradient(result, arg[1], 0, res[1]);
  return 0;
}

CSQP_EXPORT casadi_int csqp_coal_distance_gradient_n_in(void) { return 3; }
CSQP_EXPORT casadi_int csqp_coal_distance_gradient_n_out(void) { return 2; }

CSQP_EXPORT const char* csqp_coal_distance_gradient_name_in(casadi_int i) {
  static const char* const names[] = {"pair_index", "pose_a", "pose_b"};
  return i >= 0 && i < 3 ? names[i] : nullptr;
}

CSQP_EXPORT const char* csqp_coal_distance_gradient_name_out(casadi_int i) {
  static const char* const names[] = {"d", "dd_dpose_a"};
  return i >= 0 && i < 2 ? names[i] : nullptr;
}

CSQP_EXPORT const casadi_int* csqp_coal_distance_gradient_sparsity_in(casadi_int i) {
  return i == 0 ? kScalar : (i == 1 || i == 2) ? kPose : nullptr;
}

CSQP_EXPORT const casadi_int* csqp_coal_distance_gradient_sparsity_out(casadi_int i) {
  return i == 0 ? kScalar : i == 1 ? kRow : nullptr;
}

CSQP_EXPORT int csqp_coal_distance_gradient_work(casadi_int* sz_arg, casadi_int* sz_res,
                                                 casadi_int* sz_iw, casadi_int* sz_w) {
  *sz_arg = 3, *sz_res = 2, *sz_iw = 0, *sz_w = 0;
  return 0;
}

CSQP_EXPORT void csqp_coal_counters(int* retries, int* failures, int* last_failed_pair) {
  if (retries) *retries = counters.retries;
  if (failures) *failures = counters.failures;
  if (last_failed_pair) *last_failed_pair = counters.last_failed_pair;
}
