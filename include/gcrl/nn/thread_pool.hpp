// A tiny persistent thread pool for the library's compute kernels (gemm first).
//
// The products it serves take 0.01–1 ms, so the hand-off must cost about a microsecond:
// workers are created once, spin for a short while after each task (a futex wake-up costs
// tens of microseconds), and only then sleep on an atomic wait. The caller works too, and
// takes over any part no worker has claimed yet, so a late worker costs nothing but its
// share. Running a task allocates nothing. One task runs at a time; a caller that finds
// the pool busy (another user thread is inside it) is told so and runs its work itself.
#pragma once

#include <atomic>
#include <cassert>
#include <chrono>
#include <cstdint>
#include <memory>
#include <thread>
#include <vector>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace gcrl::nn::detail {

inline void cpu_relax() noexcept {
#if defined(__x86_64__) || defined(__i386__)
  _mm_pause();
#endif
}

class ThreadPool {
 public:
  // task(context, part, parts) for part in [0, parts); must not throw.
  using Task = void (*)(void* context, int part, int parts) noexcept;

  static ThreadPool& instance() {
    static ThreadPool pool;
    return pool;
  }

  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;
  ~ThreadPool() { stop_workers(); }

  // Total threads that run a task, the caller included. Not to be called while a task runs.
  int size() const noexcept { return static_cast<int>(workers_.size()) + 1; }

  // worker_init runs first on each new worker, and resize returns only when all have run
  // it: a worker's thread-local buffers are then allocated here, not in a later task.
  void resize(int threads, void (*worker_init)() = nullptr) {
    if (threads < 1) threads = 1;
    if (threads == size()) return;
    stop_workers();
    stop_.store(false, std::memory_order_relaxed);
    workers_.reserve(static_cast<std::size_t>(threads - 1));
    // The workers start from the current generation, so a task posted before one of them
    // is scheduled is still seen as new.
    const std::uint32_t seen = generation_.load(std::memory_order_acquire);
    std::atomic<int> started{0};
    for (int w = 1; w < threads; ++w) {
      workers_.emplace_back([this, seen, worker_init, &started] {
        if (worker_init != nullptr) worker_init();
        started.fetch_add(1, std::memory_order_release);
        worker_loop(seen);
      });
    }
    while (started.load(std::memory_order_acquire) != threads - 1) std::this_thread::yield();
  }

  // Runs task(context, part, parts) for every part on the caller and the workers and
  // returns once all are done. Parts are claimed, not assigned: a worker that is asleep or
  // descheduled (another process on the core) leaves its part to the caller, so a busy
  // machine degrades to one-thread speed instead of stalling. Returns false without
  // running anything when another thread holds the pool.
  bool try_run(Task task, void* context, int parts) noexcept {
    assert(parts >= 1 && parts < 65536);
    if (parts == 1 || workers_.empty()) {
      for (int part = 0; part < parts; ++part) task(context, part, parts);
      return true;
    }
    if (busy_.exchange(true, std::memory_order_acquire)) return false;
    task_ = task;
    context_ = context;
    done_.store(0, std::memory_order_relaxed);
    const std::uint32_t generation = generation_.load(std::memory_order_relaxed) + 1;
    work_.store(std::uint64_t(generation) << 32 | std::uint64_t(parts) << 16, std::memory_order_release);
    generation_.store(generation, std::memory_order_release);
    generation_.notify_all();  // a no-op (no syscall) unless a worker is asleep
    run_parts(generation);
    for (int spins = 0; done_.load(std::memory_order_acquire) != parts; ++spins) {
      // A worker holds a part; if it shares this core with something else, let it run.
      if (spins < 4096) {
        cpu_relax();
      } else {
        std::this_thread::yield();
      }
    }
    busy_.store(false, std::memory_order_release);
    return true;
  }

  // Runs f(part, parts) for every part in [0, parts) on the pool (or on the caller alone
  // when the pool is busy or has no workers); f must not throw. No allocation: f is passed
  // by address, not wrapped.
  template <class F>
  void parallel_for(int parts, F& f) noexcept {
    constexpr Task task = [](void* context, int part, int count) noexcept { (*static_cast<F*>(context))(part, count); };
    if (!try_run(task, &f, parts)) {
      for (int part = 0; part < parts; ++part) f(part, parts);
    }
  }

 private:
  ThreadPool() = default;

  // How long an idle worker spins before it sleeps: longer than the gap between the
  // products of one training step, short enough not to burn a core between steps.
  static constexpr std::chrono::microseconds spin_time{200};

  // Claims and runs parts of job `generation` until none is left. work_ packs
  // generation (32 bits) | parts (16) | next unclaimed part (16), so a claim made late
  // can never take a part of a newer job. A successful claim also means the job is not
  // finished, so task_ and context_ still belong to it.
  void run_parts(std::uint32_t generation) noexcept {
    std::uint64_t work = work_.load(std::memory_order_acquire);
    for (;;) {
      if (std::uint32_t(work >> 32) != generation) return;
      const int parts = int(work >> 16 & 0xFFFF), part = int(work & 0xFFFF);
      if (part >= parts) return;
      if (work_.compare_exchange_weak(work, work + 1, std::memory_order_acq_rel, std::memory_order_acquire)) {
        task_(context_, part, parts);
        done_.fetch_add(1, std::memory_order_acq_rel);
        work = work_.load(std::memory_order_acquire);
      }
    }
  }

  void worker_loop(std::uint32_t seen) noexcept {
    for (;;) {
      std::uint32_t now = generation_.load(std::memory_order_acquire);
      if (now == seen) {
        const auto start = std::chrono::steady_clock::now();
        for (int spins = 0; now == seen; ++spins) {
          cpu_relax();
          now = generation_.load(std::memory_order_acquire);
          if ((spins & 63) == 63 && std::chrono::steady_clock::now() - start > spin_time) {
            generation_.wait(seen, std::memory_order_acquire);
            now = generation_.load(std::memory_order_acquire);
          }
        }
      }
      seen = now;
      if (stop_.load(std::memory_order_acquire)) return;
      run_parts(now);
    }
  }

  void stop_workers() noexcept {
    if (workers_.empty()) return;
    stop_.store(true, std::memory_order_release);
    generation_.fetch_add(1, std::memory_order_release);
    generation_.notify_all();
    for (auto& worker : workers_) worker.join();
    workers_.clear();
  }

  std::vector<std::thread> workers_;
  // The hand-off state; task_ and context_ are published by the release store of work_.
  Task task_ = nullptr;
  void* context_ = nullptr;
  alignas(64) std::atomic<std::uint32_t> generation_{0};
  alignas(64) std::atomic<std::uint64_t> work_{0};
  alignas(64) std::atomic<int> done_{0};
  alignas(64) std::atomic<bool> busy_{false};
  std::atomic<bool> stop_{false};
};

}  // namespace gcrl::nn::detail

namespace gcrl::nn {

// Runs f(part, parts) for part in [0, parts) on the library's thread pool (the one gemm
// uses; set_num_threads sizes it), or all on the caller when the pool is busy. f must not
// throw; nothing is allocated.
template <class F>
void parallel_for(int parts, F& f) noexcept {
  detail::ThreadPool::instance().parallel_for(parts, f);
}

// Threads in the pool, the caller included.
inline int pool_threads() noexcept { return detail::ThreadPool::instance().size(); }

}  // namespace gcrl::nn
