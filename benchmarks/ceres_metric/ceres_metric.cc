// ceres_metric: Ceres' bundle adjustment of a closerange metric problem (self-calibration with Brown's
// backward distortion), the peer of closerange.bundle.metric.metric_bundle (see README.md).
//
// The residual is closerange's "corrected" observation equation (docs/CONVENTIONS.md,
// closerange.bundle.metric):
//
//   u = R^T (X - C),  x_proj = -f u_xy / u_z,  d = x_meas - (x0, y0),
//   a = [[1 + b1, b2], [0, 1]] d,  r2 = |a|^2,  K = k1 r2 + k2 r2^2 + k3 r2^3,
//   corrected = a (1 + K) + [p1 (r2 + 2 ax^2) + 2 p2 ax ay, 2 p1 ax ay + p2 (r2 + 2 ay^2)],
//   residual = (x_proj - corrected) / sigma   (per coordinate),
//
// so Ceres' cost 1/2 sum residual^2 is half closerange's v^T P v. Parameter blocks: one of 10 per camera
// (f x0 y0 k1 k2 k3 p1 p2 b1 b2, the fixed ones held by a SubsetManifold), one of 7 per image (the unit
// quaternion of R^T, Ceres' w x y z order, and the centre; QuaternionManifold x EuclideanManifold<3>), one of 3
// per point. Gauge (closerange's free network has inner constraints, Ceres none): the file's "gauge a b axis"
// holds image a's block and coordinate `axis` of image b's centre (7 parameters, the minimal datum).
// Levenberg-Marquardt, the points eliminated first (explicit ordering), DENSE_SCHUR or SPARSE_SCHUR.
//
// Usage: ceres_metric PROBLEM.txt [--linear-solver DENSE_SCHUR|SPARSE_SCHUR|...] [--threads N]
//                                 [--max-iterations 50] [--function-tolerance 1e-6]
//                                 [--gradient-tolerance 1e-10] [--parameter-tolerance 1e-8]
//                                 [--initial-radius 1e8] [--report] [--solution OUT.txt]
// Prints one JSON line on stdout, prefixed "CERES_METRIC_RESULT "; --report prints Ceres' FullReport
// first; --solution writes the cameras (10 a line), images (Xs Ys Zs and R image -> object row by row, 12 a
// line) and points (3 a line) with %.17g.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

#include "ceres/ceres.h"
#include "ceres/product_manifold.h"
#include "ceres/rotation.h"
#include "../ceres_common.h"

namespace {

constexpr int kCamera = 10;  // f x0 y0 k1 k2 k3 p1 p2 b1 b2
constexpr int kImage = 7;    // quaternion of R^T (w x y z), centre

struct CorrectedResidual {
  CorrectedResidual(double x, double y, double sx, double sy) : x(x), y(y), wx(1.0 / sx), wy(1.0 / sy) {}

  template <typename T>
  bool operator()(const T* const camera, const T* const image, const T* const point, T* residuals) const {
    const T D[3] = {point[0] - image[4], point[1] - image[5], point[2] - image[6]};
    T u[3];
    ceres::UnitQuaternionRotatePoint(image, D, u);  // u = R^T (X - C)
    const T& f = camera[0];
    const T px = -f * u[0] / u[2];
    const T py = -f * u[1] / u[2];
    const T& k1 = camera[3];
    const T& k2 = camera[4];
    const T& k3 = camera[5];
    const T& p1 = camera[6];
    const T& p2 = camera[7];
    const T& b1 = camera[8];
    const T& b2 = camera[9];
    const T dx = x - camera[1];
    const T dy = y - camera[2];
    const T ax = (1.0 + b1) * dx + b2 * dy;
    const T ay = dy;
    const T r2 = ax * ax + ay * ay;
    const T K = r2 * (k1 + r2 * (k2 + r2 * k3));
    const T cx = ax * (1.0 + K) + p1 * (r2 + 2.0 * ax * ax) + 2.0 * p2 * ax * ay;
    const T cy = ay * (1.0 + K) + 2.0 * p1 * ax * ay + p2 * (r2 + 2.0 * ay * ay);
    residuals[0] = (px - cx) * wx;
    residuals[1] = (py - cy) * wy;
    return true;
  }

  double x, y, wx, wy;
};

struct Problem {
  std::vector<double> cameras;  // 10 per camera
  std::vector<int> free;        // 10 per camera, 1 free
  std::vector<int> image_camera;
  std::vector<double> images;   // 7 per image
  std::vector<double> points;   // 3 per point
  std::vector<int> obs_image, obs_point;
  std::vector<double> obs;      // x y sx sy per observation
  int gauge_a = 0, gauge_b = 1, gauge_axis = 0;
};

using bench::Fail;
using bench::JsonString;

void Expect(FILE* file, const char* word, const char* path) {
  char token[64];
  if (std::fscanf(file, "%63s", token) != 1 || std::string(token) != word)
    Fail(std::string("expected '") + word + "' in " + path);
}

Problem Read(const char* path) {
  FILE* file = std::fopen(path, "r");
  if (file == nullptr) Fail(std::string("cannot open ") + path);
  Problem p;
  int version = 0, c = 0, m = 0, n = 0, k = 0;
  char residuals[32];
  Expect(file, "closerange-metric", path);
  if (std::fscanf(file, "%d %31s", &version, residuals) != 2 || version != 1)
    Fail(std::string("unknown format version in ") + path);
  if (std::string(residuals) != "corrected")
    Fail(std::string("only the 'corrected' observation equation is implemented, got '") + residuals + "'");
  Expect(file, "cameras", path);
  if (std::fscanf(file, "%d", &c) != 1 || c <= 0) Fail("bad camera count");
  p.cameras.resize(kCamera * c);
  p.free.resize(kCamera * c);
  for (int j = 0; j < c; ++j) {
    for (int i = 0; i < kCamera; ++i)
      if (std::fscanf(file, "%lf", &p.cameras[kCamera * j + i]) != 1) Fail("bad camera " + std::to_string(j));
    for (int i = 0; i < kCamera; ++i)
      if (std::fscanf(file, "%d", &p.free[kCamera * j + i]) != 1) Fail("bad free flags of camera " + std::to_string(j));
  }
  Expect(file, "images", path);
  if (std::fscanf(file, "%d", &m) != 1 || m < 2) Fail("bad image count");
  p.image_camera.resize(m);
  p.images.resize(kImage * m);
  for (int j = 0; j < m; ++j) {
    double v[12];
    if (std::fscanf(file, "%d", &p.image_camera[j]) != 1 || p.image_camera[j] < 0 || p.image_camera[j] >= c)
      Fail("bad camera of image " + std::to_string(j));
    for (double& value : v)
      if (std::fscanf(file, "%lf", &value) != 1) Fail("bad image " + std::to_string(j));
    // R (image -> object) row major; Ceres' RotationMatrixToQuaternion takes a column-major matrix, so the
    // row-major R read as column-major is R^T: the quaternion of R^T, which maps object to image vectors.
    ceres::RotationMatrixToQuaternion(v + 3, &p.images[kImage * j]);  // reads a column-major matrix
    for (int i = 0; i < 3; ++i) p.images[kImage * j + 4 + i] = v[i];
  }
  Expect(file, "points", path);
  if (std::fscanf(file, "%d", &n) != 1 || n <= 0) Fail("bad point count");
  p.points.resize(3 * n);
  for (double& value : p.points)
    if (std::fscanf(file, "%lf", &value) != 1) Fail("bad point");
  Expect(file, "observations", path);
  if (std::fscanf(file, "%d", &k) != 1 || k <= 0) Fail("bad observation count");
  p.obs_image.resize(k);
  p.obs_point.resize(k);
  p.obs.resize(4 * k);
  for (int o = 0; o < k; ++o) {
    double* v = &p.obs[4 * o];
    if (std::fscanf(file, "%d %d %lf %lf %lf %lf", &p.obs_image[o], &p.obs_point[o], v, v + 1, v + 2, v + 3) != 6)
      Fail("bad observation " + std::to_string(o));
    if (p.obs_image[o] < 0 || p.obs_image[o] >= m || p.obs_point[o] < 0 || p.obs_point[o] >= n)
      Fail("index out of range in observation " + std::to_string(o));
  }
  Expect(file, "gauge", path);
  if (std::fscanf(file, "%d %d %d", &p.gauge_a, &p.gauge_b, &p.gauge_axis) != 3 || p.gauge_a == p.gauge_b ||
      p.gauge_a < 0 || p.gauge_a >= m || p.gauge_b < 0 || p.gauge_b >= m || p.gauge_axis < 0 || p.gauge_axis > 2)
    Fail("bad gauge line");
  std::fclose(file);
  return p;
}

void Write(const char* path, const Problem& p) {
  FILE* file = std::fopen(path, "w");
  if (file == nullptr) Fail(std::string("cannot write ") + path);
  for (size_t j = 0; j < p.cameras.size() / kCamera; ++j)
    for (int i = 0; i < kCamera; ++i) std::fprintf(file, i + 1 < kCamera ? "%.17g " : "%.17g\n", p.cameras[kCamera * j + i]);
  for (size_t j = 0; j < p.image_camera.size(); ++j) {
    const double* q = &p.images[kImage * j];
    double R[9];  // R^T written column by column: R row by row
    ceres::QuaternionToRotation(q, ceres::ColumnMajorAdapter3x3(R));
    std::fprintf(file, "%.17g %.17g %.17g", q[4], q[5], q[6]);
    for (double value : R) std::fprintf(file, " %.17g", value);
    std::fprintf(file, "\n");
  }
  for (size_t i = 0; i < p.points.size(); i += 3)
    std::fprintf(file, "%.17g %.17g %.17g\n", p.points[i], p.points[i + 1], p.points[i + 2]);
  std::fclose(file);
}

using ImageManifold = ceres::ProductManifold<ceres::QuaternionManifold, ceres::EuclideanManifold<3>>;
using GaugeManifold = ceres::ProductManifold<ceres::QuaternionManifold, ceres::SubsetManifold>;

// The problem: residual blocks, manifolds, the gauge and the elimination ordering (points first).
void Build(Problem& p, ceres::Problem& problem, ceres::ParameterBlockOrdering* ordering) {
  for (size_t o = 0; o < p.obs_image.size(); ++o) {
    const double* v = &p.obs[4 * o];
    const int j = p.obs_image[o];
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<CorrectedResidual, 2, kCamera, kImage, 3>(
            new CorrectedResidual(v[0], v[1], v[2], v[3])),
        nullptr, &p.cameras[kCamera * p.image_camera[j]], &p.images[kImage * j], &p.points[3 * p.obs_point[o]]);
  }
  for (size_t c = 0; c < p.cameras.size() / kCamera; ++c) {
    double* block = &p.cameras[kCamera * c];
    if (!problem.HasParameterBlock(block)) continue;
    std::vector<int> fixed;
    for (int i = 0; i < kCamera; ++i)
      if (!p.free[kCamera * c + i]) fixed.push_back(i);
    if (fixed.size() == kCamera) problem.SetParameterBlockConstant(block);
    else if (!fixed.empty()) problem.SetManifold(block, new ceres::SubsetManifold(kCamera, fixed));
    ordering->AddElementToGroup(block, 1);
  }
  for (size_t j = 0; j < p.image_camera.size(); ++j) {
    double* block = &p.images[kImage * j];
    if (!problem.HasParameterBlock(block)) Fail("image " + std::to_string(j) + " has no observations");
    if (static_cast<int>(j) == p.gauge_b)
      problem.SetManifold(block, new GaugeManifold(ceres::QuaternionManifold{},
                                                   ceres::SubsetManifold(3, {p.gauge_axis})));
    else
      problem.SetManifold(block, new ImageManifold);
    if (static_cast<int>(j) == p.gauge_a) problem.SetParameterBlockConstant(block);
    ordering->AddElementToGroup(block, 1);
  }
  for (size_t i = 0; i < p.points.size(); i += 3)
    if (problem.HasParameterBlock(&p.points[i])) ordering->AddElementToGroup(&p.points[i], 0);
}

}  // namespace

int main(int argc, char** argv) {
  bool report = false;
  ceres::Solver::Options options = bench::LevenbergMarquardt(50);
  options.initial_trust_region_radius = 1e8;  // closerange's first lambda 1e-8
  const bench::Arguments arguments = bench::ParseArguments(
      "ceres_metric", argc, argv, options, [&](const std::string& flag, const bench::Value& value) {
        if (flag == "--initial-radius") options.initial_trust_region_radius = std::atof(value());
        else if (flag == "--report") report = true;
        else return false;
        return true;
      });
  const char* input = arguments.input;
  const char* solution = arguments.solution;

  const auto read_start = std::chrono::steady_clock::now();
  Problem p = Read(input);
  ceres::Problem problem;
  auto* ordering = new ceres::ParameterBlockOrdering;
  Build(p, problem, ordering);
  options.linear_solver_ordering.reset(ordering);
  const auto start = std::chrono::steady_clock::now();
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  const auto end = std::chrono::steady_clock::now();
  const double wall = std::chrono::duration<double>(end - start).count();
  const double setup = std::chrono::duration<double>(start - read_start).count();
  if (report) std::cout << summary.FullReport() << "\n";
  if (solution != nullptr) Write(solution, p);

  std::printf(
      "CERES_METRIC_RESULT {\"ceres_version\": %s, \"linear_solver\": %s, \"threads\": %d, "
      "\"cameras\": %zu, \"images\": %zu, \"points\": %zu, \"observations\": %zu, "
      "\"parameters\": %d, \"effective_parameters\": %d, \"residuals\": %d, "
      "\"initial_cost\": %.17g, \"final_cost\": %.17g, \"iterations\": %d, "
      "\"successful_steps\": %d, \"unsuccessful_steps\": %d, \"read_and_build_s\": %.9g, "
      "\"time_s\": %.9g, \"ceres_time_s\": %.9g, \"preprocessor_time_s\": %.9g, "
      "\"minimizer_time_s\": %.9g, \"linear_solver_time_s\": %.9g, "
      "\"residual_evaluation_time_s\": %.9g, \"jacobian_evaluation_time_s\": %.9g, "
      "\"postprocessor_time_s\": %.9g, \"schur_structure\": %s, "
      "\"termination\": %s, \"message\": %s, \"usable\": %s}\n",
      JsonString(CERES_VERSION_STRING).c_str(),
      JsonString(ceres::LinearSolverTypeToString(summary.linear_solver_type_used)).c_str(),
      summary.num_threads_used, p.cameras.size() / kCamera, p.image_camera.size(), p.points.size() / 3,
      p.obs_image.size(), summary.num_parameters, summary.num_effective_parameters, summary.num_residuals,
      summary.initial_cost, summary.final_cost,
      summary.num_successful_steps + summary.num_unsuccessful_steps, summary.num_successful_steps,
      summary.num_unsuccessful_steps, setup, wall, summary.total_time_in_seconds,
      summary.preprocessor_time_in_seconds, summary.minimizer_time_in_seconds,
      summary.linear_solver_time_in_seconds, summary.residual_evaluation_time_in_seconds,
      summary.jacobian_evaluation_time_in_seconds, summary.postprocessor_time_in_seconds,
      JsonString(summary.schur_structure_used).c_str(),
      JsonString(ceres::TerminationTypeToString(summary.termination_type)).c_str(),
      JsonString(summary.message).c_str(), summary.IsSolutionUsable() ? "true" : "false");
  return summary.IsSolutionUsable() ? 0 : 1;
}
