// gcrl::nn::gemm against a double-precision reference loop: every transpose combination,
// alpha/beta, edge tiles, padded leading dimensions, k blocking, 1 and 2 threads, and the
// claim that a steady-state call allocates nothing.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <thread>
#include <vector>

#include "gcrl/nn/gemm.hpp"

#ifdef EIGEN_RUNTIME_NO_MALLOC
#include <Eigen/Core>
#endif

namespace {

using gcrl::nn::Trans;

struct Problem {
  Trans ta, tb;
  int m, n, k;
  int lda, ldb, ldc;
  std::vector<float> a, b, c;
};

Problem make_problem(Trans ta, Trans tb, int m, int n, int k, int pad, std::mt19937& rng) {
  std::uniform_real_distribution<float> uniform(-1.0f, 1.0f);
  Problem p{ta, tb, m, n, k, 0, 0, 0, {}, {}, {}};
  const int a_rows = ta == Trans::No ? m : k, a_cols = ta == Trans::No ? k : m;
  const int b_rows = tb == Trans::No ? k : n, b_cols = tb == Trans::No ? n : k;
  p.lda = std::max(1, a_cols + pad);
  p.ldb = std::max(1, b_cols + pad);
  p.ldc = std::max(1, n + pad);
  p.a.resize(std::size_t(std::max(1, a_rows)) * p.lda);
  p.b.resize(std::size_t(std::max(1, b_rows)) * p.ldb);
  p.c.resize(std::size_t(std::max(1, m)) * p.ldc);
  for (auto& x : p.a) x = uniform(rng);
  for (auto& x : p.b) x = uniform(rng);
  for (auto& x : p.c) x = uniform(rng);
  return p;
}

// Checks p.c (after gemm) against a double reference computed from `c_before`; the
// tolerance scales with the sum of magnitudes, as a float dot product's error does.
void check_against_reference(const Problem& p, const std::vector<float>& c_before, float alpha,
                             float beta) {
  const auto a_at = [&](int i, int q) {
    return double(p.ta == Trans::No ? p.a[std::size_t(i) * p.lda + q] : p.a[std::size_t(q) * p.lda + i]);
  };
  const auto b_at = [&](int q, int j) {
    return double(p.tb == Trans::No ? p.b[std::size_t(q) * p.ldb + j] : p.b[std::size_t(j) * p.ldb + q]);
  };
  int failures = 0;
  for (int i = 0; i < p.m; ++i) {
    for (int j = 0; j < p.n; ++j) {
      double sum = 0, magnitude = 0;
      for (int q = 0; q < p.k; ++q) {
        sum += a_at(i, q) * b_at(q, j);
        magnitude += std::abs(a_at(i, q) * b_at(q, j));
      }
      const double before = c_before[std::size_t(i) * p.ldc + j];
      const double expected = alpha * sum + (beta == 0.0f ? 0.0 : beta * before);
      const double scale = std::abs(alpha) * magnitude + (beta == 0.0f ? 0.0 : std::abs(beta * before));
      const double got = p.c[std::size_t(i) * p.ldc + j];
      const double tolerance = 2e-7 * (p.k + 4) * scale + 1e-30;
      // NaN in C propagates unless beta == 0.
      const bool ok = std::isnan(expected) ? std::isnan(got) : std::abs(got - expected) <= tolerance;
      if (!ok && failures++ < 3) {
        FAIL_CHECK("ta=" << int(p.ta) << " tb=" << int(p.tb) << " m=" << p.m << " n=" << p.n << " k=" << p.k
                         << " C(" << i << "," << j << ") = " << got << ", expected " << expected);
      }
    }
  }
  // The padding between rows of C must be untouched.
  for (int i = 0; i < p.m; ++i) {
    for (int j = p.n; j < p.ldc; ++j) {
      const std::size_t at = std::size_t(i) * p.ldc + j;
      if (!(p.c[at] == c_before[at] || (std::isnan(p.c[at]) && std::isnan(c_before[at]))) && failures++ < 3) {
        FAIL_CHECK("padding of C overwritten at (" << i << "," << j << ")");
      }
    }
  }
  CHECK(failures == 0);
}

void run_and_check(Trans ta, Trans tb, int m, int n, int k, int pad, float alpha, float beta, std::mt19937& rng,
                   bool nan_in_c = false) {
  Problem p = make_problem(ta, tb, m, n, k, pad, rng);
  if (nan_in_c) {
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j) p.c[std::size_t(i) * p.ldc + j] = std::numeric_limits<float>::quiet_NaN();
    }
  }
  const std::vector<float> c_before = p.c;
  gcrl::nn::gemm<float>(ta, tb, m, n, k, alpha, p.a.data(), p.lda, p.b.data(), p.ldb, beta, p.c.data(), p.ldc);
  check_against_reference(p, c_before, alpha, beta);
}

constexpr Trans both[] = {Trans::No, Trans::Yes};

struct ThreadCount {
  explicit ThreadCount(int n) : previous(gcrl::nn::num_threads()) { gcrl::nn::set_num_threads(n); }
  ~ThreadCount() { gcrl::nn::set_num_threads(previous); }
  int previous;
};

}  // namespace

TEST_CASE("gemm: every transpose combination and edge tile, sizes 1..70") {
  std::mt19937 rng(1234);
  const int sizes[] = {1, 2, 5, 7, 8, 9, 12, 13, 15, 16, 17, 24, 25, 31, 33, 48, 64, 65, 70};
  for (Trans ta : both) {
    for (Trans tb : both) {
      for (int m : sizes) {
        for (int n : sizes) {
          for (int k : {1, 3, 16, 17, 70}) run_and_check(ta, tb, m, n, k, (m + n + k) % 3 * 5, 1.0f, 0.0f, rng);
        }
      }
    }
  }
}

TEST_CASE("gemm: products with 1 to 4 rows (the batch-1 kernels) or 1 to 4 columns") {
  std::mt19937 rng(4321);
  // n: edge blocks of 1..15 rows of W and of 1..127 columns of B; k: vector tails.
  const int widths[] = {1, 3, 4, 5, 8, 9, 12, 13, 16, 17, 31, 64, 100, 129, 300, 400};
  for (Trans ta : both) {
    for (Trans tb : both) {
      for (int m = 1; m <= 4; ++m) {
        for (int n : widths) {
          for (int k : {1, 4, 8, 15, 16, 17, 33, 400}) run_and_check(ta, tb, m, n, k, (n + k) % 3 * 3, 1.0f, 0.0f, rng);
        }
        for (float alpha : {-0.5f, 2.0f}) {
          for (float beta : {0.0f, 1.0f, -0.75f}) {
            run_and_check(ta, tb, m, 37, 29, 5, alpha, beta, rng);
            run_and_check(ta, tb, m, 400, 301, 1, alpha, beta, rng);
          }
        }
        run_and_check(ta, tb, m, 45, 70, 2, 1.0f, 0.0f, rng, true);  // beta == 0 overwrites NaN
        // 1 to 4 columns (computed as Cᵀ): a 4-wide input layer's weight gradient.
        const int n = m;
        for (int rows : {5, 17, 70, 400}) {
          for (int k : {1, 16, 33, 256}) run_and_check(ta, tb, rows, n, k, (rows + k) % 3 * 2, 1.0f, 0.0f, rng);
        }
        for (float beta : {0.0f, 1.0f, -0.75f}) run_and_check(ta, tb, 301, n, 57, 3, -1.5f, beta, rng);
        run_and_check(ta, tb, 45, n, 70, 2, 1.0f, 0.0f, rng, true);
      }
    }
  }
}

TEST_CASE("gemm: narrow products (d_model 8-32 layers): short inputs, and small weight gradients over many rows") {
  std::mt19937 rng(8765);
  for (Trans ta : both) {
    for (Trans tb : both) {
      // x·W with at most 16 outputs and 64 inputs, both sides of each bound.
      for (int m : {8, 9, 10, 13, 15, 32, 100}) {
        for (int n : {1, 5, 7, 8, 9, 16, 17}) {
          for (int k : {1, 5, 8, 13, 24, 30, 64, 65}) run_and_check(ta, tb, m, n, k, (m + n + k) % 3 * 2, 1.0f, 0.0f, rng);
        }
      }
      // dYᵀ·X with up to 32 × 32 results over many rows, as is and transposed (n < m).
      for (int m : {5, 8, 13, 24, 32, 33}) {
        for (int n : {5, 8, 17, 24, 32, 33}) run_and_check(ta, tb, m, n, 1568, (m + n) % 3, 1.0f, 0.0f, rng);
      }
      for (float beta : {1.0f, -0.75f}) {
        run_and_check(ta, tb, 100, 8, 24, 1, -1.5f, beta, rng);
        run_and_check(ta, tb, 24, 8, 300, 2, 0.5f, beta, rng);
        run_and_check(ta, tb, 8, 24, 300, 3, 2.0f, beta, rng);
      }
      run_and_check(ta, tb, 24, 8, 70, 2, 1.0f, 0.0f, rng, true);  // beta == 0 overwrites NaN
      run_and_check(ta, tb, 40, 16, 8, 2, 1.0f, 0.0f, rng, true);
      run_and_check(ta, tb, 27, 8, 24, 2, 1.0f, 0.0f, rng, true);
    }
  }
}

TEST_CASE("gemm: alpha, beta, padded leading dimensions") {
  std::mt19937 rng(99);
  for (Trans ta : both) {
    for (Trans tb : both) {
      for (float alpha : {1.0f, -0.5f, 2.0f}) {
        for (float beta : {0.0f, 1.0f, 0.25f, -1.0f}) {
          run_and_check(ta, tb, 37, 70, 29, 7, alpha, beta, rng);
          run_and_check(ta, tb, 13, 9, 300, 1, alpha, beta, rng);
          run_and_check(ta, tb, 64, 64, 64, 16, alpha, beta, rng);
        }
      }
    }
  }
}

TEST_CASE("gemm: beta == 0 overwrites NaN in C") {
  std::mt19937 rng(7);
  for (Trans ta : both) {
    for (Trans tb : both) {
      run_and_check(ta, tb, 23, 50, 19, 3, 1.0f, 0.0f, rng, true);
      run_and_check(ta, tb, 40, 9, 64, 0, 0.5f, 0.0f, rng, true);
    }
  }
}

TEST_CASE("gemm: k == 0 and alpha == 0 give C = beta * C") {
  std::mt19937 rng(5);
  for (Trans ta : both) {
    for (Trans tb : both) {
      for (float beta : {0.0f, 1.0f, 0.5f}) {
        run_and_check(ta, tb, 17, 33, 0, 2, 1.0f, beta, rng);
        run_and_check(ta, tb, 17, 33, 0, 2, 1.0f, beta, rng, true);
        run_and_check(ta, tb, 9, 65, 12, 1, 0.0f, beta, rng);
      }
    }
  }
}

TEST_CASE("gemm: training-step shapes, k and n blocking, 1 and 2 threads") {
  std::mt19937 rng(2024);
  for (int threads : {1, 2}) {
    ThreadCount scope(threads);
    CAPTURE(threads);
    // y = x Wᵀ, dx = dy W, dW += dyᵀ x for a 400-wide layer at batch 256.
    run_and_check(Trans::No, Trans::Yes, 256, 400, 400, 0, 1.0f, 0.0f, rng);
    run_and_check(Trans::No, Trans::No, 256, 400, 300, 0, 1.0f, 0.0f, rng);
    run_and_check(Trans::Yes, Trans::No, 400, 400, 256, 0, 1.0f, 1.0f, rng);
    run_and_check(Trans::No, Trans::Yes, 256, 9, 400, 0, 1.0f, 1.0f, rng);
    run_and_check(Trans::Yes, Trans::No, 9, 400, 256, 0, 1.0f, 1.0f, rng);
    run_and_check(Trans::Yes, Trans::No, 400, 4, 256, 0, 1.0f, 1.0f, rng);
    // Larger than one cache block in every dimension, odd sizes, padded strides.
    for (Trans ta : both) {
      for (Trans tb : both) run_and_check(ta, tb, 301, 701, 613, 5, 0.75f, 0.5f, rng);
    }
  }
}

TEST_CASE("gemm: concurrent callers share the pool safely") {
  ThreadCount scope(2);
  std::mt19937 rng(11);
  Problem p1 = make_problem(Trans::No, Trans::Yes, 200, 300, 200, 0, rng);
  Problem p2 = make_problem(Trans::Yes, Trans::No, 200, 300, 200, 0, rng);
  const std::vector<float> c1 = p1.c, c2 = p2.c;
  auto work = [](Problem& p) {
    for (int repeat = 0; repeat < 20; ++repeat) {
      gcrl::nn::gemm<float>(p.ta, p.tb, p.m, p.n, p.k, 1.0f, p.a.data(), p.lda, p.b.data(), p.ldb, 0.0f,
                            p.c.data(), p.ldc);
    }
  };
  std::thread other([&] { work(p2); });
  work(p1);
  other.join();
  check_against_reference(p1, c1, 1.0f, 0.0f);
  check_against_reference(p2, c2, 1.0f, 0.0f);
}

TEST_CASE("gemm: double precision") {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  for (Trans ta : both) {
    for (Trans tb : both) {
      const int m = 7, n = 5, k = 9, ld = 11;
      std::vector<double> a(std::size_t(ld) * ld), b(std::size_t(ld) * ld), c(std::size_t(m) * ld);
      for (auto& x : a) x = uniform(rng);
      for (auto& x : b) x = uniform(rng);
      for (auto& x : c) x = uniform(rng);
      std::vector<double> expected = c;
      for (int i = 0; i < m; ++i) {
        for (int j = 0; j < n; ++j) {
          double sum = 0;
          for (int q = 0; q < k; ++q) {
            sum += (ta == Trans::No ? a[std::size_t(i) * ld + q] : a[std::size_t(q) * ld + i]) *
                   (tb == Trans::No ? b[std::size_t(q) * ld + j] : b[std::size_t(j) * ld + q]);
          }
          expected[std::size_t(i) * ld + j] = 0.5 * sum - 2.0 * c[std::size_t(i) * ld + j];
        }
      }
      gcrl::nn::gemm<double>(ta, tb, m, n, k, 0.5, a.data(), ld, b.data(), ld, -2.0, c.data(), ld);
      for (std::size_t i = 0; i < c.size(); ++i) CHECK(c[i] == doctest::Approx(expected[i]).epsilon(1e-12));
    }
  }
}

TEST_CASE("gemm: no allocation in steady state") {
  std::mt19937 rng(17);
  for (int threads : {1, 2}) {
    ThreadCount scope(threads);
    std::vector<Problem> problems;
    for (Trans ta : both) {
      for (Trans tb : both) {
        problems.push_back(make_problem(ta, tb, 256, 400, 400, 0, rng));
        problems.push_back(make_problem(ta, tb, 256, 9, 300, 0, rng));
        problems.push_back(make_problem(ta, tb, 100, 4, 256, 0, rng));
        problems.push_back(make_problem(ta, tb, 1, 400, 400, 0, rng));
        problems.push_back(make_problem(ta, tb, 3, 9, 300, 0, rng));
      }
    }
    auto run_all = [&] {
      for (auto& p : problems) {
        gcrl::nn::gemm<float>(p.ta, p.tb, p.m, p.n, p.k, 1.0f, p.a.data(), p.lda, p.b.data(), p.ldb, 1.0f,
                              p.c.data(), p.ldc);
      }
    };
    run_all();  // warm-up: the workspaces grow here
    const long before = gcrl::nn::detail::workspace_allocations().load();
#ifdef EIGEN_RUNTIME_NO_MALLOC
    Eigen::internal::set_is_malloc_allowed(false);
#endif
    for (int repeat = 0; repeat < 3; ++repeat) run_all();
#ifdef EIGEN_RUNTIME_NO_MALLOC
    Eigen::internal::set_is_malloc_allowed(true);
#endif
    CHECK(gcrl::nn::detail::workspace_allocations().load() == before);
  }
}
