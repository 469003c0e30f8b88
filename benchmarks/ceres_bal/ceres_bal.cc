// ceres_bal: Ceres' own bundle adjustment of a BAL problem, the faithful peer of
// closerange.bundle.bal.solve_bal (see README.md).
//
// One parameter block of 9 per camera (angle-axis rotation, translation, f, k1, k2)
// and one of 3 per point, the classic autodiff SnavelyReprojectionError of Ceres'
// examples/bundle_adjuster and simple_bundle_adjuster (no loss, nothing fixed),
// Levenberg-Marquardt, DENSE_SCHUR or SPARSE_SCHUR with Ceres' default (automatic)
// ordering, which eliminates the points first.
//
// Usage: ceres_bal PROBLEM.txt [--linear-solver DENSE_SCHUR|SPARSE_SCHUR|...]
//                              [--threads N] [--max-iterations 100]
//                              [--function-tolerance 1e-6] [--gradient-tolerance 1e-10]
//                              [--parameter-tolerance 1e-8] [--progress]
//                              [--solution OUT.txt]
// Prints one JSON line on stdout, prefixed "CERES_BAL_RESULT ", and, with --solution,
// writes the solved cameras (9 a line) then points (3 a line) with %.17g.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <string>
#include <vector>

#include "ceres/ceres.h"
#include "ceres/rotation.h"
#include "../ceres_common.h"

namespace {

struct SnavelyReprojectionError {
  SnavelyReprojectionError(double observed_x, double observed_y)
      : observed_x(observed_x), observed_y(observed_y) {}

  template <typename T>
  bool operator()(const T* const camera, const T* const point, T* residuals) const {
    // P = R X + t, R from the angle-axis camera[0, 1, 2].
    T p[3];
    ceres::AngleAxisRotatePoint(camera, point, p);
    p[0] += camera[3];
    p[1] += camera[4];
    p[2] += camera[5];
    // p = -P / P_z (the camera looks along -z).
    const T xp = -p[0] / p[2];
    const T yp = -p[1] / p[2];
    // Radial distortion.
    const T& k1 = camera[7];
    const T& k2 = camera[8];
    const T r2 = xp * xp + yp * yp;
    const T distortion = 1.0 + r2 * (k1 + k2 * r2);
    const T& focal = camera[6];
    residuals[0] = focal * distortion * xp - observed_x;
    residuals[1] = focal * distortion * yp - observed_y;
    return true;
  }

  static ceres::CostFunction* Create(double observed_x, double observed_y) {
    return new ceres::AutoDiffCostFunction<SnavelyReprojectionError, 2, 9, 3>(
        new SnavelyReprojectionError(observed_x, observed_y));
  }

  double observed_x;
  double observed_y;
};

struct BALProblem {
  int num_cameras = 0, num_points = 0, num_observations = 0;
  std::vector<int> camera_index, point_index;
  std::vector<double> observations;  // 2 per observation
  std::vector<double> parameters;    // 9 per camera, then 3 per point

  double* camera(int i) { return parameters.data() + 9 * i; }
  double* point(int j) { return parameters.data() + 9 * num_cameras + 3 * j; }
};

using bench::Fail;
using bench::JsonString;

BALProblem ReadBAL(const char* path) {
  FILE* file = std::fopen(path, "r");
  if (file == nullptr) Fail(std::string("cannot open ") + path);
  BALProblem p;
  if (std::fscanf(file, "%d %d %d", &p.num_cameras, &p.num_points, &p.num_observations) != 3 ||
      p.num_cameras <= 0 || p.num_points <= 0 || p.num_observations <= 0)
    Fail(std::string("bad header in ") + path);
  p.camera_index.resize(p.num_observations);
  p.point_index.resize(p.num_observations);
  p.observations.resize(2 * p.num_observations);
  for (int k = 0; k < p.num_observations; ++k) {
    if (std::fscanf(file, "%d %d %lf %lf", &p.camera_index[k], &p.point_index[k],
                    &p.observations[2 * k], &p.observations[2 * k + 1]) != 4)
      Fail("bad observation " + std::to_string(k) + " in " + path);
    if (p.camera_index[k] < 0 || p.camera_index[k] >= p.num_cameras || p.point_index[k] < 0 ||
        p.point_index[k] >= p.num_points)
      Fail("index out of range in observation " + std::to_string(k) + " in " + path);
  }
  p.parameters.resize(9 * p.num_cameras + 3 * p.num_points);
  for (size_t i = 0; i < p.parameters.size(); ++i)
    if (std::fscanf(file, "%lf", &p.parameters[i]) != 1)
      Fail("bad parameter " + std::to_string(i) + " in " + path);
  std::fclose(file);
  return p;
}

void WriteSolution(const char* path, BALProblem& p) {
  FILE* file = std::fopen(path, "w");
  if (file == nullptr) Fail(std::string("cannot write ") + path);
  for (int i = 0; i < p.num_cameras; ++i) {
    for (int k = 0; k < 9; ++k) std::fprintf(file, k ? " %.17g" : "%.17g", p.camera(i)[k]);
    std::fprintf(file, "\n");
  }
  for (int j = 0; j < p.num_points; ++j)
    std::fprintf(file, "%.17g %.17g %.17g\n", p.point(j)[0], p.point(j)[1], p.point(j)[2]);
  std::fclose(file);
}

}  // namespace

int main(int argc, char** argv) {
  ceres::Solver::Options options = bench::LevenbergMarquardt(100);
  const bench::Arguments arguments = bench::ParseArguments(
      "ceres_bal", argc, argv, options, [&](const std::string& flag, const bench::Value&) {
        if (flag != "--progress") return false;
        options.minimizer_progress_to_stdout = true;
        options.logging_type = ceres::PER_MINIMIZER_ITERATION;
        return true;
      });
  const char* input = arguments.input;
  const char* solution = arguments.solution;

  BALProblem bal = ReadBAL(input);
  ceres::Problem problem;
  for (int k = 0; k < bal.num_observations; ++k)
    problem.AddResidualBlock(
        SnavelyReprojectionError::Create(bal.observations[2 * k], bal.observations[2 * k + 1]),
        nullptr, bal.camera(bal.camera_index[k]), bal.point(bal.point_index[k]));

  ceres::Solver::Summary summary;
  const auto start = std::chrono::steady_clock::now();
  ceres::Solve(options, &problem, &summary);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (options.minimizer_progress_to_stdout) std::cout << summary.FullReport() << "\n";
  if (solution != nullptr) WriteSolution(solution, bal);

  std::printf(
      "CERES_BAL_RESULT {\"ceres_version\": %s, \"linear_solver\": %s, \"threads\": %d, "
      "\"cameras\": %d, \"points\": %d, \"observations\": %d, "
      "\"initial_cost\": %.17g, \"final_cost\": %.17g, \"iterations\": %d, "
      "\"successful_steps\": %d, \"unsuccessful_steps\": %d, "
      "\"time_s\": %.9g, \"ceres_time_s\": %.9g, \"preprocessor_time_s\": %.9g, "
      "\"minimizer_time_s\": %.9g, \"linear_solver_time_s\": %.9g, "
      "\"residual_evaluation_time_s\": %.9g, \"jacobian_evaluation_time_s\": %.9g, "
      "\"termination\": %s, \"message\": %s, \"usable\": %s}\n",
      JsonString(CERES_VERSION_STRING).c_str(),
      JsonString(ceres::LinearSolverTypeToString(summary.linear_solver_type_used)).c_str(),
      summary.num_threads_used, bal.num_cameras, bal.num_points, bal.num_observations,
      summary.initial_cost, summary.final_cost,
      summary.num_successful_steps + summary.num_unsuccessful_steps, summary.num_successful_steps,
      summary.num_unsuccessful_steps, wall, summary.total_time_in_seconds,
      summary.preprocessor_time_in_seconds, summary.minimizer_time_in_seconds,
      summary.linear_solver_time_in_seconds, summary.residual_evaluation_time_in_seconds,
      summary.jacobian_evaluation_time_in_seconds,
      JsonString(ceres::TerminationTypeToString(summary.termination_type)).c_str(),
      JsonString(summary.message).c_str(), summary.IsSolutionUsable() ? "true" : "false");
  return summary.IsSolutionUsable() ? 0 : 1;
}
