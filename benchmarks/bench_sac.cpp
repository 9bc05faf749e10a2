// One full SAC update (critics, actor, α, target EMA; nn/sac_agent.hpp) at batch 256 on
// HalfCheetah's shapes (obs 17, action 6), hidden 256, one thread: the workload of
// scripts/torch_sac_bench, which runs cleanRL's update in PyTorch, so the two can be put side by
// side. Batches come from a pool of 16, cycled, as torch_bench does; a second benchmark adds the
// uniform draw from a 100k-row replay buffer. The GFLOP/s counter counts the matrix products
// this update computes (actor: 2 forwards + 1 backward; critics: 6 forwards, 2 backwards with
// weight gradients, 2 input-only backwards), a backward as twice its forward.
//
// The binary counts every heap allocation (it interposes malloc, which operator new and Eigen
// both reach), and refuses to time an update that allocates: the "allocations" counter is
// the count per update over the first updates after the agent's construction, and must read 0.
#include <benchmark/benchmark.h>

#include <atomic>
#include <cstddef>
#include <vector>

#include "gcrl/algo/replay_buffer.hpp"
#include "gcrl/nn/sac_agent.hpp"

// ---- heap allocation counting: malloc and friends forward to glibc's own ----------------------
namespace {
std::atomic<long> heap_allocations{0};
}
extern "C" {
void* __libc_malloc(std::size_t size);
void* __libc_calloc(std::size_t count, std::size_t size);
void* __libc_realloc(void* pointer, std::size_t size);
void* __libc_memalign(std::size_t alignment, std::size_t size);
void* malloc(std::size_t size) noexcept {
  heap_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(size);
}
void* calloc(std::size_t count, std::size_t size) noexcept {
  heap_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(count, size);
}
void* realloc(void* pointer, std::size_t size) noexcept {
  heap_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(pointer, size);
}
void* aligned_alloc(std::size_t alignment, std::size_t size) noexcept {
  heap_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(alignment, size);
}
int posix_memalign(void** out, std::size_t alignment, std::size_t size) noexcept {
  heap_allocations.fetch_add(1, std::memory_order_relaxed);
  *out = __libc_memalign(alignment, size);
  return *out ? 0 : 12;  // ENOMEM
}
}

namespace {

constexpr int batch_size = 256;
constexpr int obs_dim = 17;
constexpr int action_dim = 6;
constexpr int hidden = 256;
constexpr int pool = 16;
using Agent = gcrl::nn::SacAgent<float, obs_dim, action_dim, hidden>;

constexpr double forward_flops_per_row(std::initializer_list<int> widths) {
  double flops = 0;
  const int* w = widths.begin();
  for (std::size_t i = 0; i + 1 < widths.size(); ++i) flops += 2.0 * w[i] * w[i + 1];
  return flops;
}
constexpr double actor_flops = forward_flops_per_row({obs_dim, hidden, hidden}) + 2 * 2.0 * hidden * action_dim;
constexpr double critic_flops = forward_flops_per_row({obs_dim + action_dim, hidden, hidden, 1});
constexpr double update_flops = batch_size * ((2 + 2) * actor_flops + (6 + 2 * 2 + 2) * critic_flops);

Agent::Batch random_batch(gcrl::Rng& rng) {
  Agent::Batch batch;
  batch.resize(batch_size);
  for (int i = 0; i < batch.observations.size(); ++i) batch.observations.data()[i] = float(rng.normal());
  for (int i = 0; i < batch.next_observations.size(); ++i) batch.next_observations.data()[i] = float(rng.normal());
  for (int i = 0; i < batch.actions.size(); ++i) batch.actions.data()[i] = float(rng.uniform(-1.0, 1.0));
  for (int r = 0; r < batch_size; ++r) {
    batch.rewards(r, 0) = float(rng.normal());
    batch.bootstrap(r, 0) = rng.below(50) == 0 ? 0.0f : 1.0f;
  }
  return batch;
}

// Whether the counting sees both routes to the heap (a failed interposition would read 0).
bool counting_works() {
  const long before = heap_allocations.load();
  auto* vector = new std::vector<float>(100);
  Eigen::VectorXf eigen_vector(100);
  benchmark::DoNotOptimize(eigen_vector.data());
  delete vector;
  return heap_allocations.load() - before >= 3;
}

// Heap allocations per update over the first 8 updates after construction (-1: the count is
// not to be trusted).
template <class Step>
double allocations_per_update(Step&& step) {
  if (!counting_works()) return -1;
  const long before = heap_allocations.load();
  for (int i = 0; i < 8; ++i) step();
  return double(heap_allocations.load() - before) / 8.0;
}

void sac_update(benchmark::State& state) {
  gcrl::nn::set_num_threads(1);
  gcrl::Rng rng(0);
  gcrl::nn::SacAgentConfig config;
  Agent agent(config, rng);
  std::vector<Agent::Batch> batches;
  for (int i = 0; i < pool; ++i) batches.push_back(random_batch(rng));
  std::size_t next = 0;
  auto step = [&] { benchmark::DoNotOptimize(agent.update(batches[next++ % pool], rng)); };
  const double allocations = allocations_per_update(step);
  if (allocations != 0) state.SkipWithError("the SAC update allocates on the heap");
  for (auto _ : state) step();
  state.counters["GFLOP/s"] = benchmark::Counter(update_flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["allocations"] = allocations;
  state.counters["params"] = double(agent.actor_parameters().parameter_count() +
                                    agent.critic_parameters().parameter_count() + 1);
}

// The same, each update on a fresh uniform batch from a replay buffer of 100k transitions.
void sac_update_with_sampling(benchmark::State& state) {
  gcrl::nn::set_num_threads(1);
  gcrl::Rng rng(0);
  gcrl::nn::SacAgentConfig config;
  Agent agent(config, rng);
  gcrl::algo::ReplayBuffer<float, obs_dim, action_dim> buffer(100'000);
  gcrl::Vec<double, obs_dim> observation, next_observation;
  gcrl::Vec<double, action_dim> action;
  for (int i = 0; i < 100'000; ++i) {
    for (int d = 0; d < obs_dim; ++d) observation[d] = rng.normal(), next_observation[d] = rng.normal();
    for (int j = 0; j < action_dim; ++j) action[j] = rng.uniform(-1.0, 1.0);
    buffer.add(observation, action, rng.normal(), next_observation, rng.below(50) == 0);
  }
  Agent::Batch batch;
  batch.resize(batch_size);
  auto step = [&] {
    buffer.sample(batch_size, rng, batch);
    benchmark::DoNotOptimize(agent.update(batch, rng));
  };
  const double allocations = allocations_per_update(step);
  if (allocations != 0) state.SkipWithError("the SAC update allocates on the heap");
  for (auto _ : state) step();
  state.counters["GFLOP/s"] = benchmark::Counter(update_flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["allocations"] = allocations;
}

BENCHMARK(sac_update)->Name("sac_update/obs17-act6-256x2-B256")->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(sac_update_with_sampling)
    ->Name("sac_update+sample/obs17-act6-256x2-B256")
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
