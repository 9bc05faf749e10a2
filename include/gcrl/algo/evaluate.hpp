// Evaluation of a goal-conditioned policy: N episodes toward sampled goals, actions chosen
// greedily; success when the final state's goal distance is below the environment's
// threshold (GCSL's "Eval success ratio" and "Eval avg final dist"). As in the reference, an
// episode of H steps is the states s_0 .. s_{H-1} (what the buffer stores), so the final state
// is s_{H-1}, reached after H - 1 actions; the action at s_{H-1} would change nothing measured
// and is not taken. It also measures
// how varied the policy's behaviour is, which exposes a collapse to one constant action, and
// how often a decision would change toward another goal, which exposes a policy that ignores
// its goal (however varied its actions).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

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
  // Share of decisions whose greedy action changes when the goal is replaced by another sampled
  // goal (same observation and history): 0 for a policy blind to its goal.
  double goal_sensitivity = 0.0;
  int episodes = 0;
  int top_action = -1;            // the most frequent action among those taken (-1: none)
};

namespace detail {
struct Decision {
  int action;
  double entropy;             // of the distribution the action came from
  bool changes_with_goal;     // the greedy action toward the other goal differs
};

// The other goals of the sensitivity check come from their own generator, so the episodes'
// goals and starts are those of an evaluation without it.
inline constexpr std::uint64_t other_goal_seed = 0x60a1'5e75'1f1e'0000;

// Runs the episodes; choose(observation, goal, other_goal) returns a Decision.
template <env::DiscreteGoalEnv Env, class Choose, class BeginEpisode>
EvaluationResult run_evaluation(Env& env, int episodes, int horizon, Rng& rng, Choose&& choose,
                                BeginEpisode&& begin_episode) {
  EvaluationResult result;
  std::array<std::int64_t, Env::num_actions> counts{};
  std::int64_t decisions = 0;
  std::int64_t goal_changes = 0;
  double entropy_sum = 0.0;
  Rng other_goals(other_goal_seed);
  int successes = 0;
  double distance_sum = 0.0;
  for (int episode = 0; episode < episodes; ++episode) {
    const auto goal = env.sample_goal(rng);
    auto observation = env.reset(rng);
    begin_episode();
    for (int t = 0; t + 1 < horizon; ++t) {
      const Decision decision = choose(observation, goal, env.sample_goal(other_goals));
      entropy_sum += decision.entropy;
      goal_changes += decision.changes_with_goal;
      ++counts[std::size_t(decision.action)];
      ++decisions;
      observation = env.step(decision.action).observation;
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
    result.goal_sensitivity = double(goal_changes) / double(decisions);
  }
  return result;
}
}  // namespace detail

// Runs `episodes` greedy episodes of `horizon` states. The rng draws the goals and starts.
template <env::DiscreteGoalEnv Env, GcslPolicyFor<Env> Policy>
EvaluationResult evaluate(Env& env, Policy& policy, int episodes, int horizon, Rng& rng) {
  return detail::run_evaluation(
      env, episodes, horizon, rng,
      [&](const auto& observation, const auto& goal, const auto& other_goal) {
        const auto& logits = policy.logits(observation, goal);
        const int action = argmax(logits);
        const double entropy = softmax_entropy(logits);
        return detail::Decision{action, entropy, argmax(policy.logits_with_goal(other_goal)) != action};
      },
      [&] { policy.reset_episode(); });
}

// The same measure for a policy that acts uniformly at random: the baseline to beat. It has
// no greedy action, and its goal sensitivity counts as 0.
template <env::DiscreteGoalEnv Env>
EvaluationResult evaluate_random(Env& env, int episodes, int horizon, Rng& rng) {
  const double uniform_entropy = std::log(double(Env::num_actions));
  return detail::run_evaluation(
      env, episodes, horizon, rng,
      [&](const auto&, const auto&, const auto&) {
        return detail::Decision{static_cast<int>(rng.below(Env::num_actions)), uniform_entropy, false};
      },
      [] {});
}

}  // namespace gcrl::algo
