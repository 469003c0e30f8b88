// ceres_common.h: what the Ceres peers in benchmarks/ (ceres_bal, ceres_metric) share: the failure
// message, JSON strings, and the command line of the solver options with its checks.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <functional>
#include <string>

#include "ceres/ceres.h"

namespace bench {

// The program's name in messages (set by ParseArguments).
inline std::string program = "ceres";

[[noreturn]] inline void Fail(const std::string& message) {
  std::fprintf(stderr, "%s: %s\n", program.c_str(), message.c_str());
  std::exit(2);
}

inline std::string JsonString(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += static_cast<unsigned char>(c) < 0x20 ? ' ' : c;
  }
  return out + "\"";
}

// Levenberg-Marquardt with Ceres' default tolerances (function 1e-6, gradient 1e-10, parameter 1e-8), one
// thread, silent.
inline ceres::Solver::Options LevenbergMarquardt(int max_iterations) {
  ceres::Solver::Options options;
  options.minimizer_type = ceres::TRUST_REGION;
  options.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  options.max_num_iterations = max_iterations;
  options.function_tolerance = 1e-6;
  options.gradient_tolerance = 1e-10;
  options.parameter_tolerance = 1e-8;
  options.num_threads = 1;
  options.minimizer_progress_to_stdout = false;
  options.logging_type = ceres::SILENT;
  return options;
}

struct Arguments {
  const char* input = nullptr;     // the problem file
  const char* solution = nullptr;  // --solution OUT.txt
};

// The flag's value: the next argument (a failure if there is none).
using Value = std::function<const char*()>;

// Parses the shared flags (--linear-solver, --threads, --max-iterations, --function-tolerance,
// --gradient-tolerance, --parameter-tolerance, --solution) into `options`, one positional argument (the
// problem file) and the program's own flags through `own(flag, value)` (true where it knew the flag);
// fails on anything else, a missing file, an unknown linear solver or fewer than one thread.
inline Arguments ParseArguments(const char* name, int argc, char** argv, ceres::Solver::Options& options,
                                const std::function<bool(const std::string&, const Value&)>& own) {
  program = name;
  Arguments arguments;
  std::string linear_solver = "DENSE_SCHUR";
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    const Value value = [&]() -> const char* {
      if (i + 1 >= argc) Fail(arg + " needs a value");
      return argv[++i];
    };
    if (arg == "--linear-solver") linear_solver = value();
    else if (arg == "--threads") options.num_threads = std::atoi(value());
    else if (arg == "--max-iterations") options.max_num_iterations = std::atoi(value());
    else if (arg == "--function-tolerance") options.function_tolerance = std::atof(value());
    else if (arg == "--gradient-tolerance") options.gradient_tolerance = std::atof(value());
    else if (arg == "--parameter-tolerance") options.parameter_tolerance = std::atof(value());
    else if (arg == "--solution") arguments.solution = value();
    else if (own(arg, value)) continue;
    else if (arguments.input == nullptr && arg.rfind("--", 0) != 0) arguments.input = argv[i];
    else Fail("unknown argument " + arg);
  }
  if (arguments.input == nullptr)
    Fail(std::string("usage: ") + name + " PROBLEM.txt [--linear-solver S] [--threads N] ... (see its README)");
  if (!ceres::StringToLinearSolverType(linear_solver, &options.linear_solver_type))
    Fail("unknown linear solver " + linear_solver);
  if (options.num_threads < 1) Fail("--threads must be at least 1");
  return arguments;
}

}  // namespace bench
