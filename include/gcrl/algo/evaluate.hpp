// Evaluation of a goal-conditioned policy: N episodes toward sampled goals, actions chosen
// greedily; success when the final state's goal distance is below the environment's
// threshold (GCSL's "Eval success ratio" and "Eval avg final dist"). As in the reference, an
// episode of H steps is the states s_0 .. s_{H-1} (what the buffer stores), so the final state
// is s_{H-1}, reached after H - 1 actions; the action at s_{H-1} would change nothing measured
// and is not taken. It also measures
// how varied the policy's behaviour is, which exposes a collapse to one constant action.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <utility>

#include "gcrl/algo/gcsl_policy.hpp"
#include "gcrl/core/categorical.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/goal_env.hpp"

namespace gcrl::algo {

struct EvaluationResult {
  double success_ratio = 0.0;
  double final_distance = 0.0;
  double action_entropy = 0.0;    // mean entropy (nats) of the policy's action distribution
  double top_action_share = 0.0;  // share of the most frequent action among those taken
  int episodes = 0;
  int top_action = -1;            // the most frequent action among those taken (-1: none)
};

namespace detail {
// Runs the episodes; choose(observation, goal) returns {action, entropy of its distribution}.
template <env::DiscreteGoalEnv Env, class Choose, class BeginEpisode>
EvaluationResult run_evaluation(Env& env, int episodes, int horizon, Rng& rng, Choose&& choose,
                                BeginEpisode&& begin_episode) {
  EvaluationResult result;
  std::array<std::int64_t, Env::num_actions> counts{};
  std::int64_t decisions = 0;
  double entropy_sum = 0.0;
  int successes = 0;
  double distance_sum = 0.0;
  for (int episode = 0; episode < episodes; ++episode) {
    const auto goal = env.sample_goal(rng);
    auto observation = env.reset(rng);
    begin_episode();
    for (int t = 0; t + 1 < horizon; ++t) {
      const auto [action, entropy] = choose(observation, goal);
      entropy_sum += entropy;
      ++counts[std::size_t(action)];
      ++decisions;
      observation = env.step(action).observation;
    }
    const double distance = Env::goal_distance(Env::achieved_goal(observation), goal);
    distance_sum += distance;
    if (distance < Env::success_threshold) ++successes;
  }
  result.episodes = episodes;
  if (episodes > 0 && decisions > 0) {
    result.success_ratio = double(successes) / episodes;
    result.final_distance = distance_sum / episodes;
    result.action_entropy = entropy_sum / double(decisions);
    const auto top = std::max_element(counts.begin(), counts.end());
    result.top_action = static_cast<int>(top - counts.begin());
    result.top_action_share = double(*top) / double(decisions);
  }
  return result;
}
}  // namespace detail

// Runs `episodes` greedy episodes of `horizon` states. The rng draws the goals and starts.
template <env::DiscreteGoalEnv Env, GcslPolicyFor<Env> Policy>
EvaluationResult evaluate(Env& env, Policy& policy, int episodes, int horizon, Rng& rng) {
  return detail::run_evaluation(
      env, episodes, horizon, rng,
      [&](const auto& observation, const auto& goal) {
        const auto& logits = policy.logits(observation, goal);
        return std::pair{argmax(logits), softmax_entropy(logits)};
      },
      [&] { policy.reset_episode(); });
}

// The same measure for a policy that acts uniformly at random: the baseline to beat.
template <env::DiscreteGoalEnv Env>
EvaluationResult evaluate_random(Env& env, int episodes, int horizon, Rng& rng) {
  const double uniform_entropy = std::log(double(Env::num_actions));
  return detail::run_evaluation(
      env, episodes, horizon, rng,
      [&](const auto&, const auto&) { return std::pair{static_cast<int>(rng.below(Env::num_actions)), uniform_entropy}; },
      [] {});
}

}  // namespace gcrl::algo
