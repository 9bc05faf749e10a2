#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include "gcrl/algo/collapse_detector.hpp"
#include "gcrl/gcsl.hpp"

using namespace gcrl;
using namespace gcrl::algo;
using Env = env::Discretized<env::PointMass<env::Layout::Empty>>;

namespace {

// A policy with hand-written logits and no parameters: only acting is exercised.
template <class Logits>
struct FixedPolicy {
  using Scalar = float;
  using Batch = GoalConditionedBatch<float, Env::obs_dim, Env::goal_dim>;
  static constexpr int obs_dim = Env::obs_dim;
  static constexpr int goal_dim = Env::goal_dim;
  static constexpr int num_actions = Env::num_actions;
  static constexpr bool needs_trajectories = false;

  Logits make_logits;
  ParameterArena<float> arena{0};
  PredictedActions<num_actions> no_predictions{};
  Vec<double, obs_dim> last_observation = Vec<double, obs_dim>::Zero();

  ParameterArena<float>& parameters() { return arena; }
  const ParameterArena<float>& parameters() const { return arena; }
  double accumulate_gradients(const Batch&) { return 0.0; }
  const PredictedActions<num_actions>& batch_predictions() const { return no_predictions; }
  void reset_episode() {}
  Vec<float, num_actions> logits(const Vec<double, obs_dim>& observation, const Vec<double, goal_dim>& goal) {
    last_observation = observation;
    return make_logits(observation, goal);
  }
  Vec<float, num_actions> logits_with_goal(const Vec<double, goal_dim>& goal) const {
    return make_logits(last_observation, goal);
  }
  int act(const Vec<double, obs_dim>& observation, const Vec<double, goal_dim>& goal, ActionMode mode,
          Rng& rng) {
    return select_action(logits(observation, goal), mode, rng);
  }
};

template <class Logits>
FixedPolicy<Logits> fixed_policy(Logits logits) {
  return FixedPolicy<Logits>{std::move(logits)};
}

// Always the same logits: action `favoured` gets `margin` more than every other action.
auto constant_policy(int favoured, float margin) {
  return fixed_policy([favoured, margin](const auto&, const auto&) {
    Vec<float, Env::num_actions> logits = Vec<float, Env::num_actions>::Zero();
    logits[favoured] = margin;
    return logits;
  });
}

// Confident, and heads toward the goal: each action scores by how well it points there.
auto goal_seeking_policy() {
  return fixed_policy([](const Vec<double, 2>& observation, const Vec<double, 2>& goal) {
    const Vec<double, 2> direction = goal - observation;
    const double length = direction.norm();
    Vec<float, Env::num_actions> logits;
    for (int a = 0; a < Env::num_actions; ++a) {
      const auto action = Env::continuous_action(a);
      const Vec<double, 2> move{double(action[0]), double(action[1])};
      logits[a] = length > 1e-9 ? float(20.0 * move.dot(direction) / length) : 0.0f;
    }
    return logits;
  });
}

// Confident and varied, but blind to the goal: its action is a scramble of the position.
auto goal_blind_policy() {
  return fixed_policy([](const Vec<double, 2>& observation, const Vec<double, 2>&) {
    const auto cell = static_cast<long long>(std::floor(37.0 * observation[0] + 91.0 * observation[1]));
    Vec<float, Env::num_actions> logits = Vec<float, Env::num_actions>::Zero();
    logits[int(((cell % Env::num_actions) + Env::num_actions) % Env::num_actions)] = 10.0f;
    return logits;
  });
}

static_assert(GcslPolicyFor<decltype(constant_policy(0, 1.0f)), Env>);
static_assert(GcslPolicyFor<decltype(goal_seeking_policy()), Env>);

constexpr int episodes = 20;
constexpr int horizon = 50;

template <class Policy>
EvaluationResult evaluate_with(Policy policy) {
  Env env;
  Rng rng(7);
  return evaluate(env, policy, episodes, horizon, rng);
}

std::string contents(std::FILE* file) {
  std::rewind(file);
  std::string text;
  char buffer[512];
  std::size_t n = 0;
  while ((n = std::fread(buffer, 1, sizeof buffer, file)) > 0) text.append(buffer, n);
  std::fclose(file);
  return text;
}

std::string progress_output(const EvaluationEvent& event) {
  std::FILE* file = std::tmpfile();
  REQUIRE(file != nullptr);
  {
    ProgressBar bar(file);
    const int state = 0;
    bar.on_evaluation(event, state);
  }
  return contents(file);
}

}  // namespace

TEST_CASE("collapsed: needs both a dominant action and a near-zero entropy") {
  const double log9 = std::log(9.0);
  EvaluationResult result;
  result.episodes = 10;
  result.top_action = 3;
  result.top_action_share = 0.97;
  result.action_entropy = 0.05 * log9;
  CHECK(collapsed(result, 9));
  CHECK_FALSE(collapsed(result, 1));  // one action: nothing to collapse from
  CHECK_FALSE(collapsed(result, 0));  // unknown action count

  result.top_action_share = 0.7;  // varied enough
  CHECK_FALSE(collapsed(result, 9));
  CHECK(collapsed(result, 9, CollapseCriteria{0.65, 0.1}));

  result.top_action_share = 0.97;
  result.action_entropy = 0.2 * log9;  // still hesitant
  CHECK_FALSE(collapsed(result, 9));
  CHECK(collapsed(result, 9, CollapseCriteria{0.95, 0.3}));

  CHECK_FALSE(collapsed(EvaluationResult{}, 9));  // no episodes run
}

// Evaluations recorded on lunar (4 actions): the goal-blind full decoder collected greedily
// (docs/runs/lunar-greedy-full-s-goal-last-0 at 200k and 185k) is collapsed; the greedy MLP at
// its lowest entropy (runs/detector/, 140k) and full-s at its largest share (55k) are not.
TEST_CASE("collapsed: the recorded goal-blind run is, the recorded healthy ones are not") {
  auto evaluation = [](double share, double entropy) {
    EvaluationResult result;
    result.episodes = 50;
    result.top_action_share = share;
    result.action_entropy = entropy;
    return result;
  };
  CHECK(collapsed(evaluation(0.869, 0.0106), 4));
  CHECK(collapsed(evaluation(0.773, 0.0184), 4));
  CHECK_FALSE(collapsed(evaluation(0.372, 0.139), 4));
  CHECK_FALSE(collapsed(evaluation(0.463, 1.176), 4));
}

TEST_CASE("collapsed fires on a constant confident policy, not on a goal-seeking or random one") {
  const auto constant = evaluate_with(constant_policy(2, 10.0f));
  CHECK(constant.top_action == 2);
  CHECK(constant.top_action_share == doctest::Approx(1.0));
  CHECK(constant.action_entropy < 0.01);
  CHECK(collapsed(constant, Env::num_actions));

  // Always the same action, but unsure of it: not the collapse this detects.
  const auto hesitant = evaluate_with(constant_policy(2, 1.0f));
  CHECK(hesitant.top_action_share == doctest::Approx(1.0));
  CHECK(hesitant.action_entropy > 0.1 * std::log(9.0));
  CHECK_FALSE(collapsed(hesitant, Env::num_actions));

  const auto healthy = evaluate_with(goal_seeking_policy());
  MESSAGE("goal-seeking: top share ", healthy.top_action_share, ", entropy ", healthy.action_entropy,
          ", success ", healthy.success_ratio);
  CHECK(healthy.top_action_share < 0.6);
  CHECK(healthy.action_entropy < 0.1 * std::log(9.0));  // as confident as a collapse: variety alone saves it
  CHECK_FALSE(collapsed(healthy, Env::num_actions));

  Env env;
  Rng rng(7);
  const auto random = evaluate_random(env, episodes, horizon, rng);
  CHECK(random.top_action_share < 0.25);
  CHECK(random.action_entropy == doctest::Approx(std::log(9.0)));
  CHECK_FALSE(collapsed(random, Env::num_actions));
}

TEST_CASE("ignores_goal fires on a goal-blind policy however varied, not on a goal-seeking one") {
  const auto seeking = evaluate_with(goal_seeking_policy());
  MESSAGE("goal-seeking: goal sensitivity ", seeking.goal_sensitivity);
  CHECK(seeking.goal_sensitivity > 0.5);
  CHECK_FALSE(ignores_goal(seeking, Env::num_actions));

  const auto blind = evaluate_with(goal_blind_policy());
  MESSAGE("goal-blind: top share ", blind.top_action_share, ", entropy ", blind.action_entropy);
  CHECK(blind.goal_sensitivity == 0.0);
  CHECK_FALSE(collapsed(blind, Env::num_actions));  // varied: the share test alone would pass it
  CHECK(ignores_goal(blind, Env::num_actions));
  CHECK_FALSE(ignores_goal(blind, 1));                   // one action: nothing to choose
  CHECK_FALSE(ignores_goal(EvaluationResult{}, 9));      // no episodes run
  CHECK(evaluate_with(constant_policy(2, 10.0f)).goal_sensitivity == 0.0);

  EvaluationResult barely;
  barely.episodes = 1;
  barely.goal_sensitivity = 0.06;
  CHECK_FALSE(ignores_goal(barely, 9));
  CHECK(ignores_goal(barely, 9, CollapseCriteria{0.75, 0.1, 0.07}));
}

// Recorded runs at 200k steps, evaluated by `gcsl --evaluate` (docs/results.md, session 13):
// the two goal-last full decoders (sampled and argmax collection) against the healthy lunar
// runs with the lowest sensitivity (gated+tgt+vr, the MLP).
TEST_CASE("ignores_goal: the recorded goal-last runs do, the recorded healthy ones do not") {
  auto evaluation = [](double sensitivity) {
    EvaluationResult result;
    result.episodes = 50;
    result.goal_sensitivity = sensitivity;
    return result;
  };
  CHECK(ignores_goal(evaluation(0.0), 4));
  CHECK_FALSE(ignores_goal(evaluation(0.486), 4));
  CHECK_FALSE(ignores_goal(evaluation(0.558), 4));
}

TEST_CASE("the goal-sensitivity check leaves the evaluation's episodes as they were") {
  // The other goals have their own generator: the rng ends where plain acting leaves it.
  Env env;
  Rng rng(7);
  auto policy = goal_seeking_policy();
  evaluate(env, policy, episodes, horizon, rng);
  Rng replay(7);
  for (int episode = 0; episode < episodes; ++episode) {
    env.sample_goal(replay);
    env.reset(replay);
  }
  CHECK(rng() == replay());
}

TEST_CASE("ProgressBar warns on a collapsed evaluation and stays quiet on a healthy one") {
  EvaluationEvent event;
  event.step = 12'345;
  event.gradient_steps = 1'000;
  event.num_actions = Env::num_actions;

  event.result = evaluate_with(constant_policy(2, 10.0f));
  const auto warning = progress_output(event);
  CHECK(warning.find("warning: policy collapsed at step 12345") == 0);  // not a terminal: no leading '\n'
  CHECK(warning.find("action 2 taken 100.0% of the time") != std::string::npos);
  CHECK(warning.find("entropy 0.00") != std::string::npos);
  CHECK(warning.back() == '\n');
  CHECK(std::count(warning.begin(), warning.end(), '\n') == 1);

  event.result = evaluate_with(goal_seeking_policy());
  CHECK(progress_output(event).empty());

  event.result = evaluate_with(goal_blind_policy());
  const auto blind = progress_output(event);
  CHECK(blind == "warning: policy ignores its goal at step 12345: another goal changes 0.0% of its actions\n");

  event.result = evaluate_with(constant_policy(2, 10.0f));
  event.gradient_steps = 0;  // not trained yet: no judgement
  CHECK(progress_output(event).empty());
  event.gradient_steps = 1'000;
  event.num_actions = 0;  // unknown: no judgement
  CHECK(progress_output(event).empty());
}

TEST_CASE("StatusLine off a terminal: a line per draw, at most one per interval but the final, warnings between") {
  std::FILE* file = std::tmpfile();
  REQUIRE(file != nullptr);
  StatusLine line(file);
  CHECK(line.due(false));  // the first draw is always due
  line.draw("step %d", 1);
  CHECK_FALSE(line.due(false));  // a log file gets a line every ~10 s, not every call
  CHECK(line.due(true));         // the final draw is never skipped
  line.draw("step %d", 2);
  line.print_line("warning: %s", "collapse");
  line.finish();
  CHECK(contents(file) == "step 1\nstep 2\nwarning: collapse\n");

  ProgressEvent event;
  event.step = 250;
  event.total_steps = 1000;
  event.session_start_step = 50;
  event.session_seconds = 2.0;  // 100 steps/s this session: 750 steps left take 7.5 s
  const ProgressText text = progress_text(event);
  CHECK(std::string(text.bar) == std::string(7, '#') + std::string(21, '.'));
  CHECK(text.percent == doctest::Approx(25.0));
  CHECK(text.steps_per_second == doctest::Approx(100.0));
  CHECK(std::string(text.time_left) == " 0m08s");
}

namespace {

// Keeps the action count the latest evaluation event carried.
struct Recorder {
  int evaluations = 0;
  int num_actions = -1;
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    ++evaluations;
    num_actions = event.num_actions;
  }
};

}  // namespace

TEST_CASE("GCSL reports the environment's action count with each evaluation") {
  Env env;
  Rng rng(3);
  nn::MlpPolicy<float, 2, 2, 9, 32, 32> policy(rng);
  gcsl::Config config;
  config.total_steps = 500;
  config.explore_steps = 500;
  config.start_policy_steps = 1'000;  // no updates: only the events matter here
  config.eval_every = 250;
  config.eval_episodes = 2;
  Recorder recorder;
  gcsl::train(env, policy, config, rng, recorder);
  CHECK(recorder.evaluations >= 1);
  CHECK(recorder.num_actions == Env::num_actions);
}
