// The position-wise feed-forward sublayer of a transformer block (Vaswani et al. 2017, eq. 2):
//   FF(x) = dropout(act(x·W1ᵀ + b1))·W2ᵀ + b2,
// torch's linear2(dropout(activation(linear1(x)))). The two Linear layers take their names
// from the caller: "linear1"/"linear2" in nn.TransformerEncoderLayer, "mlp.0"/"mlp.2" in a
// GPT block. The hidden dropout is optional (a GPT block has none there).
#pragma once

#include <string>
#include <type_traits>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/hash_dropout.hpp"
#include "gcrl/nn/linear.hpp"

namespace gcrl::nn {

template <class S, int D, int Hidden, Activation Act>
class FeedForward {
 public:
  static constexpr std::size_t arena_size = Linear<S, D, Hidden>::arena_size + Linear<S, Hidden, D>::arena_size;

  struct Workspace {
    Rows<S, Hidden> pre;      // linear1's output, the activation's input
    Rows<S, Hidden> hidden;   // dropout(act(pre))
    Rows<S, D> output;
    Rows<S, Hidden> d_hidden;  // backward
    HashDropout::Mask mask;
  };

  FeedForward(ParameterArena<S>& arena, const std::string& first, const std::string& second, double dropout,
              Rng rng)
      : linear1(arena, first), linear2(arena, second), dropout_(dropout, rng) {}

  void init_default(Rng& rng) {
    linear1.init_default(rng);
    linear2.init_default(rng);
  }
  void set_training(bool training) { dropout_.set_training(training); }
  Rng& rng() { return dropout_.rng(); }

  // x: B × D  →  ws.output: B × D
  const Rows<S, D>& forward(const Rows<S, D>& x, Workspace& ws) {
    linear1.forward(x, ws.pre);
    Act::forward(ws.pre, ws.hidden);
    ws.mask = dropout_.draw();
    // In place: the activation's backward reads its input, or (ReLU) only the sign of its
    // output, which dropout keeps where the gradient survives.
    if (ws.mask.active) dropout_.apply<false>(ws.mask, ws.hidden.data(), ws.hidden.data(), std::size_t(ws.hidden.size()));
    linear2.forward(ws.hidden, ws.output);
    return ws.output;
  }

  // x: B × D as in forward, dy: B × D  →  dx: B × D (skipped when null; may alias dy);
  // accumulates the parameter gradients.
  void backward(const Rows<S, D>& x, const Rows<S, D>& dy, Workspace& ws, Rows<S, D>* dx) {
    linear2.backward(ws.hidden, dy, &ws.d_hidden);
    if (ws.mask.active)
      dropout_.apply<false>(ws.mask, ws.d_hidden.data(), ws.d_hidden.data(), std::size_t(ws.d_hidden.size()));
    if constexpr (reads_input) {
      Act::backward(ws.pre, ws.d_hidden, ws.d_hidden);
    } else {
      Act::backward(ws.hidden, ws.d_hidden, ws.d_hidden);
    }
    linear1.backward(x, ws.d_hidden, dx);
  }

  Linear<S, D, Hidden> linear1;
  Linear<S, Hidden, D> linear2;

 private:
  // Activations whose backward needs more than the sign of their output (Tanh) would need the
  // undropped output kept; the blocks' activations do not.
  static_assert(std::is_same_v<Act, ReLU> || requires { Act::backward_reads_input; },
                "FeedForward: the activation's backward must read its input, or be ReLU");
  static constexpr bool reads_input = [] {
    if constexpr (requires { Act::backward_reads_input; }) {
      return bool(Act::backward_reads_input);
    } else {
      return false;
    }
  }();
  HashDropout dropout_;
};

}  // namespace gcrl::nn
