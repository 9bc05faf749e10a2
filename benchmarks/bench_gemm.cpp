// gcrl::nn::gemm on the products of a GCSL MLP training step (batch 256), on 1 and 2
// threads, next to plain Eigen `C.noalias() = A * B` on the same shapes.
//   forward  y  = x·Wᵀ   gemm(No, Yes, B, Out, In)
//   backward dx = dy·W   gemm(No, No,  B, In, Out)
//   weights  dW += dyᵀ·x gemm(Yes, No, Out, In, B)
// Eigen 3.4 product code trips GCC 12's -Wmaybe-uninitialized false positive on AVX-512
// intrinsics; the warning is about Eigen's code, not this file.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <random>
#include <string>
#include <vector>

#include "gcrl/nn/gemm.hpp"

namespace {

using gcrl::nn::Trans;
using Matrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

enum class Kind { Forward, InputGrad, WeightGrad };

struct Shape {
  Kind kind;
  int batch, in, out;
};

// Layers of 16→400→400→9 and 4→400→300→9 at batch 256 (the others repeat these shapes).
constexpr Shape shapes[] = {
    {Kind::Forward, 256, 4, 400},      {Kind::Forward, 256, 16, 400},     {Kind::Forward, 256, 400, 400},   {Kind::Forward, 256, 400, 300},
    {Kind::Forward, 256, 400, 9},      {Kind::InputGrad, 256, 400, 400}, {Kind::InputGrad, 256, 400, 300},
    {Kind::InputGrad, 256, 400, 9},    {Kind::WeightGrad, 256, 16, 400}, {Kind::WeightGrad, 256, 400, 400},
    {Kind::WeightGrad, 256, 400, 300}, {Kind::WeightGrad, 256, 400, 9},  {Kind::WeightGrad, 256, 4, 400},
};

Matrix random_matrix(int rows, int cols, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uniform(-1.0f, 1.0f);
  Matrix x(rows, cols);
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] = uniform(rng);
  return x;
}

std::string name_of(const Shape& s) {
  const char* kind = s.kind == Kind::Forward ? "fwd_xWt" : s.kind == Kind::InputGrad ? "dx_dyW" : "dW_dytx";
  return std::string(kind) + "/B" + std::to_string(s.batch) + "_in" + std::to_string(s.in) + "_out" +
         std::to_string(s.out);
}

double flops_of(const Shape& s) { return 2.0 * s.batch * s.in * s.out; }

void bench_gcrl(benchmark::State& state, Shape s, int threads) {
  gcrl::nn::set_num_threads(threads);
  const Matrix x = random_matrix(s.batch, s.in, 1), w = random_matrix(s.out, s.in, 2);
  const Matrix dy = random_matrix(s.batch, s.out, 3);
  Matrix y(s.batch, s.out), dx(s.batch, s.in), dw = Matrix::Zero(s.out, s.in);
  for (auto _ : state) {
    switch (s.kind) {
      case Kind::Forward:
        gcrl::nn::gemm<float>(Trans::No, Trans::Yes, s.batch, s.out, s.in, 1.0f, x.data(), s.in, w.data(), s.in,
                              0.0f, y.data(), s.out);
        benchmark::DoNotOptimize(y.data());
        break;
      case Kind::InputGrad:
        gcrl::nn::gemm<float>(Trans::No, Trans::No, s.batch, s.in, s.out, 1.0f, dy.data(), s.out, w.data(), s.in,
                              0.0f, dx.data(), s.in);
        benchmark::DoNotOptimize(dx.data());
        break;
      case Kind::WeightGrad:
        gcrl::nn::gemm<float>(Trans::Yes, Trans::No, s.out, s.in, s.batch, 1.0f, dy.data(), s.out, x.data(), s.in,
                              1.0f, dw.data(), s.in);
        benchmark::DoNotOptimize(dw.data());
        break;
    }
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(flops_of(s) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  gcrl::nn::set_num_threads(1);
}

void bench_eigen(benchmark::State& state, Shape s, int threads) {
#ifdef _OPENMP
  Eigen::setNbThreads(threads);
#else
  if (threads != 1) {
    state.SkipWithError("Eigen runs multithreaded only when built with -fopenmp");
    return;
  }
#endif
  const Matrix x = random_matrix(s.batch, s.in, 1), w = random_matrix(s.out, s.in, 2);
  const Matrix dy = random_matrix(s.batch, s.out, 3);
  Matrix y(s.batch, s.out), dx(s.batch, s.in), dw = Matrix::Zero(s.out, s.in);
  for (auto _ : state) {
    switch (s.kind) {
      case Kind::Forward:
        y.noalias() = x * w.transpose();
        benchmark::DoNotOptimize(y.data());
        break;
      case Kind::InputGrad:
        dx.noalias() = dy * w;
        benchmark::DoNotOptimize(dx.data());
        break;
      case Kind::WeightGrad:
        dw.noalias() += dy.transpose() * x;
        benchmark::DoNotOptimize(dw.data());
        break;
    }
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(flops_of(s) * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
#ifdef _OPENMP
  Eigen::setNbThreads(1);
#endif
}

const bool registered = [] {
  for (const Shape& s : shapes) {
    for (int threads : {1, 2}) {
      const std::string suffix = "/threads:" + std::to_string(threads);
      benchmark::RegisterBenchmark(("gcrl/" + name_of(s) + suffix).c_str(), bench_gcrl, s, threads)->UseRealTime();
      benchmark::RegisterBenchmark(("eigen/" + name_of(s) + suffix).c_str(), bench_eigen, s, threads)->UseRealTime();
    }
  }
  return true;
}();

}  // namespace
