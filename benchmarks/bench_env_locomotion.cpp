// Environment steps per second of the MuJoCo locomotion tasks (Hopper, Walker2d, HalfCheetah),
// against the bare MuJoCo loop one step makes (write ctrl, frame_skip x mj_step) on the same
// shared model, so the wrapper's overhead (action clipping, reward terms, observation, health
// check, step counter) reads off as the ratio. Both loops run the same uniform-random actions
// in [-1, 1] from the same noisy starts and reset at the same steps (where the environment's
// episodes ended, by termination or the 1000-step limit, in a dry run), so they simulate the
// very same trajectories; the setup checks that they do, bit for bit. BM_PairedOverhead runs
// the two in lockstep and times each step, for an overhead figure a busy machine cannot skew. The environment draws its
// starts (reset(rng)); the bare loop copies the starts the dry run recorded, since the same
// draws written out again may round differently (FMA contraction) and part by an ulp.
#include <benchmark/benchmark.h>
#include <mujoco/mujoco.h>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <ctime>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/half_cheetah.hpp"
#include "gcrl/env/hopper.hpp"
#include "gcrl/env/walker2d.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::HalfCheetah;
using gcrl::env::Hopper;
using gcrl::env::Walker2d;

constexpr std::uint64_t seed = 1;
constexpr int episodes_per_cycle = 16;  // then the starts repeat (the rng is reseeded)

// The action of step t of every episode, and where the environment's episodes end.
template <class Env>
struct Schedule {
  std::vector<typename Env::Action> actions;
  std::vector<int> episode_lengths;
  std::vector<typename Env::Qpos> start_qpos;
  std::vector<typename Env::Qvel> start_qvel;
};

template <class Env>
const Schedule<Env>& schedule() {
  static const Schedule<Env> shared = [] {
    Schedule<Env> plan;
    Rng action_rng(seed + 1);
    plan.actions.resize(Env::max_episode_steps);
    for (auto& action : plan.actions) {
      for (int k = 0; k < Env::action_dim; ++k) action[k] = action_rng.uniform(-1.0, 1.0);
    }
    Env env;
    Rng rng(seed);
    for (int episode = 0; episode < episodes_per_cycle; ++episode) {
      env.reset(rng);
      plan.start_qpos.push_back(env.qpos());
      plan.start_qvel.push_back(env.qvel());
      int length = 0;
      while (true) {
        const auto result = env.step(plan.actions[static_cast<std::size_t>(length++)]);
        if (result.terminated || result.truncated) break;
      }
      plan.episode_lengths.push_back(length);
    }
    return plan;
  }();
  return shared;
}

// Walks the schedule: begin_episode(episode) at each episode start, step(t) for each step.
template <class Env, class Begin, class Step>
void run_schedule(benchmark::State& state, Begin&& begin_episode, Step&& step) {
  const Schedule<Env>& plan = schedule<Env>();
  std::size_t episode = 0;
  int t = 0;
  for (auto _ : state) {
    if (t == 0) {
      if (episode == plan.episode_lengths.size()) episode = 0;
      begin_episode(episode);
    }
    step(t);
    if (++t == plan.episode_lengths[episode]) {
      t = 0;
      ++episode;
    }
  }
  std::int64_t steps = 0;
  for (int length : plan.episode_lengths) steps += length;
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
  state.counters["mean_episode"] = static_cast<double>(steps) / static_cast<double>(plan.episode_lengths.size());
}

// What Env::reset does to MuJoCo, from the recorded start of the episode.
template <class Env>
void bare_reset(const mjModel* m, mjData* d, std::size_t episode) {
  const Schedule<Env>& plan = schedule<Env>();
  mj_resetData(m, d);
  for (int i = 0; i < Env::nq; ++i) d->qpos[i] = plan.start_qpos[episode][i];
  for (int i = 0; i < Env::nv; ++i) d->qvel[i] = plan.start_qvel[episode][i];
  mj_forward(m, d);
}

// What Env::step does to MuJoCo: the actions are within [-1, 1] already.
template <class Env>
void bare_step(const mjModel* m, mjData* d, const typename Env::Action& action) {
  for (int k = 0; k < Env::action_dim; ++k) d->ctrl[k] = action[k];
  for (int frame = 0; frame < Env::frame_skip; ++frame) mj_step(m, d);
}

template <class Env>
void BM_BareStep(benchmark::State& state) {
  const mjModel* m = Env::shared_model().get();
  const Schedule<Env>& plan = schedule<Env>();
  mjData* d = mj_makeData(m);
  // Check once that the bare loop reproduces the environment's first episode exactly.
  {
    Env reference;
    Rng reference_rng(seed);
    reference.reset(reference_rng);
    bare_reset<Env>(m, d, 0);
    for (int t = 0; t < plan.episode_lengths[0]; ++t) {
      reference.step(plan.actions[static_cast<std::size_t>(t)]);
      bare_step<Env>(m, d, plan.actions[static_cast<std::size_t>(t)]);
    }
    for (int i = 0; i < Env::nq; ++i) {
      if (reference.data()->qpos[i] != d->qpos[i]) {
        state.SkipWithError("the bare loop does not reproduce the environment's trajectory");
        mj_deleteData(d);
        return;
      }
    }
  }
  run_schedule<Env>(
      state, [&](std::size_t episode) { bare_reset<Env>(m, d, episode); },
      [&](int t) {
        bare_step<Env>(m, d, plan.actions[static_cast<std::size_t>(t)]);
        benchmark::DoNotOptimize(d->qpos[0]);
        benchmark::DoNotOptimize(d->qvel[0]);
      });
  mj_deleteData(d);
}

template <class Env>
void BM_EnvStep(benchmark::State& state) {
  const Schedule<Env>& plan = schedule<Env>();
  Env env;
  Rng rng(seed);
  run_schedule<Env>(
      state,
      [&](std::size_t episode) {
        if (episode == 0) rng.reseed(seed);
        benchmark::DoNotOptimize(env.reset(rng));
      },
      [&](int t) {
        auto result = env.step(plan.actions[static_cast<std::size_t>(t)]);
        benchmark::DoNotOptimize(result);
      });
}

// Both in lockstep, each step timed on its own in thread CPU time (the order alternating), so
// that a machine shared with other work slows both alike: the overhead of the wrapper, in
// percent of the bare step, is the ratio of the two sums. On a loaded machine this is steadier
// than the ratio of the two benchmarks above, run minutes apart.
// This thread's CPU time: time the thread was preempted for (the machine is shared) is not
// charged to whichever step it fell in.
struct ThreadCpuClock {
  using duration = std::chrono::nanoseconds;
  using time_point = std::chrono::time_point<ThreadCpuClock, duration>;
  static time_point now() {
    timespec now{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &now);
    return time_point(duration(std::int64_t{now.tv_sec} * 1'000'000'000 + now.tv_nsec));
  }
};

template <class Env>
void BM_PairedOverhead(benchmark::State& state) {
  using Clock = ThreadCpuClock;
  const Schedule<Env>& plan = schedule<Env>();
  const mjModel* m = Env::shared_model().get();
  mjData* d = mj_makeData(m);
  Env env;
  Rng rng(seed);
  Clock::duration env_time{}, bare_time{};
  std::int64_t steps = 0;
  run_schedule<Env>(
      state,
      [&](std::size_t episode) {
        if (episode == 0) rng.reseed(seed);
        benchmark::DoNotOptimize(env.reset(rng));
        bare_reset<Env>(m, d, episode);
      },
      [&](int t) {
        const auto& action = plan.actions[static_cast<std::size_t>(t)];
        const auto timed_env = [&] {
          const auto start = Clock::now();
          auto result = env.step(action);
          benchmark::DoNotOptimize(result);
          env_time += Clock::now() - start;
        };
        const auto timed_bare = [&] {
          const auto start = Clock::now();
          bare_step<Env>(m, d, action);
          benchmark::DoNotOptimize(d->qpos[0]);
          benchmark::DoNotOptimize(d->qvel[0]);
          bare_time += Clock::now() - start;
        };
        if (steps++ % 2 == 0) {
          timed_env();
          timed_bare();
        } else {
          timed_bare();
          timed_env();
        }
      });
  const bool same = Eigen::Map<const typename Env::Qpos>(d->qpos) == env.qpos();
  mj_deleteData(d);
  if (!same) {
    state.SkipWithError("the bare loop and the environment parted");
    return;
  }
  const double env_seconds = std::chrono::duration<double>(env_time).count();
  const double bare_seconds = std::chrono::duration<double>(bare_time).count();
  state.counters.erase("steps/s");  // one iteration is a step of each: not a rate of either
  state.counters["env_us"] = 1e6 * env_seconds / static_cast<double>(steps);
  state.counters["bare_us"] = 1e6 * bare_seconds / static_cast<double>(steps);
  state.counters["overhead_%"] = 100.0 * (env_seconds - bare_seconds) / bare_seconds;
}

BENCHMARK_TEMPLATE(BM_BareStep, Hopper);
BENCHMARK_TEMPLATE(BM_EnvStep, Hopper);
BENCHMARK_TEMPLATE(BM_BareStep, Walker2d);
BENCHMARK_TEMPLATE(BM_EnvStep, Walker2d);
BENCHMARK_TEMPLATE(BM_BareStep, HalfCheetah);
BENCHMARK_TEMPLATE(BM_EnvStep, HalfCheetah);
BENCHMARK_TEMPLATE(BM_PairedOverhead, Hopper);
BENCHMARK_TEMPLATE(BM_PairedOverhead, Walker2d);
BENCHMARK_TEMPLATE(BM_PairedOverhead, HalfCheetah);

}  // namespace
