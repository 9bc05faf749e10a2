// Everything a GCSL user needs: the nn core, the MLP and transformer policies (and the EMA
// target wrapper), the goal environments, the GCSL trainer and evaluation, and the observers
// (progress bar with collapse warnings, CSV curve, checkpoints).
#pragma once

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/retained_heap.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/tensor.hpp"

#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/ema.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/gradient_clipping.hpp"
#include "gcrl/nn/mlp_policy.hpp"
#include "gcrl/nn/target_network_policy.hpp"
#include "gcrl/nn/transformer_policy.hpp"

#include "gcrl/env/discretized.hpp"
#include "gcrl/env/door.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/lunar_goal.hpp"
#include "gcrl/env/point_mass.hpp"
#include "gcrl/env/pusher.hpp"

#include "gcrl/algo/checkpoint_writer.hpp"
#include "gcrl/algo/collapse_detector.hpp"
#include "gcrl/algo/curve_writer.hpp"
#include "gcrl/algo/evaluate.hpp"
#include "gcrl/algo/gcsl.hpp"
#include "gcrl/algo/progress_bar.hpp"
