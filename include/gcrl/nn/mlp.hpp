// A multi-layer perceptron over a compile-time list of widths:
// Mlp<S, ReLU, 4, 400, 300, 9> is Linear(4→400) → ReLU → Linear(400→300) → ReLU → Linear(300→9).
// The last layer has no activation. Tensors are named "<prefix>.<2i>.weight" like the
// PyTorch twin nn.Sequential(Linear, Act, Linear, Act, Linear), so state_dicts load as they are.
#pragma once

#include <array>
#include <string>
#include <tuple>
#include <utility>

#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/linear.hpp"

namespace gcrl::nn {

namespace detail {
template <class S, class Indices, int... Widths>
struct MlpTypes;
template <class S, std::size_t... I, int... Widths>
struct MlpTypes<S, std::index_sequence<I...>, Widths...> {
  static constexpr std::array<int, sizeof...(Widths)> widths{Widths...};
  using Layers = std::tuple<Linear<S, widths[I], widths[I + 1]>...>;
  using Outputs = std::tuple<Rows<S, widths[I + 1]>...>;
};
}  // namespace detail

template <class S, Activation Act, int... Widths>
class Mlp {
  static_assert(sizeof...(Widths) >= 2, "an MLP needs at least an input and an output width");
  // The activations run in place, so the backward sees only their outputs: an activation whose
  // derivative needs its input (GELU) would give wrong gradients here. Use FeedForward for it.
  static_assert(!requires { Act::backward_reads_input; }, "Mlp supports output-derivative activations only (ReLU, Tanh)");
  using Types = detail::MlpTypes<S, std::make_index_sequence<sizeof...(Widths) - 1>, Widths...>;

 public:
  static constexpr std::array<int, sizeof...(Widths)> widths{Widths...};
  static constexpr std::size_t num_layers = sizeof...(Widths) - 1;
  static constexpr int in_features = widths.front();
  static constexpr int out_features = widths.back();
  using Layers = typename Types::Layers;
  static constexpr std::size_t arena_size = []<std::size_t... I>(std::index_sequence<I...>) {
    return (std::tuple_element_t<I, Layers>::arena_size + ...);
  }(std::make_index_sequence<num_layers>{});

  // Activations of one batch, sized on the first forward and reused afterwards.
  struct Workspace {
    typename Types::Outputs outputs;   // post-activation output of every layer
    typename Types::Outputs gradients; // gradient of the loss w.r.t. each output
    const Rows<S, out_features>& output() const { return std::get<num_layers - 1>(outputs); }
    // Where the caller writes dLoss/dOutput before backward(x, ws, dx).
    Rows<S, out_features>& output_gradient() { return std::get<num_layers - 1>(gradients); }
  };

  Mlp(ParameterArena<S>& arena, const std::string& prefix)
      : Mlp(arena, prefix, std::make_index_sequence<num_layers>{}) {}

  void init_default(Rng& rng) {
    std::apply([&](auto&... layer) { (layer.init_default(rng), ...); }, layers);
  }

  // x: B × in  →  ws.output(): B × out
  const Rows<S, out_features>& forward(const Rows<S, in_features>& x, Workspace& ws) const {
    forward_from<0>(x, ws);
    return ws.output();
  }

  // Needs the forward's workspace. dy: B × out  →  dx: B × in (skipped when null).
  // Accumulates parameter gradients.
  void backward(const Rows<S, in_features>& x, const Rows<S, out_features>& dy, Workspace& ws,
                Rows<S, in_features>* dx) {
    ws.output_gradient() = dy;
    backward(x, ws, dx);
  }
  // The same, with dLoss/dOutput already in ws.output_gradient() (saves a copy).
  void backward(const Rows<S, in_features>& x, Workspace& ws, Rows<S, in_features>* dx) {
    backward_from<num_layers - 1>(x, ws, dx);
  }

  template <std::size_t I>
  auto& layer() { return std::get<I>(layers); }
  template <std::size_t I>
  const auto& layer() const { return std::get<I>(layers); }

  Layers layers;

 private:
  template <std::size_t... I>
  Mlp(ParameterArena<S>& arena, const std::string& prefix, std::index_sequence<I...>)
      // A braced list evaluates left to right, so tensors are carved in layer order.
      : layers{std::tuple_element_t<I, Layers>(arena, prefix + "." + std::to_string(2 * I))...} {}

  template <std::size_t I, class Input>
  void forward_from(const Input& x, Workspace& ws) const {
    auto& y = std::get<I>(ws.outputs);
    std::get<I>(layers).forward(x, y);
    if constexpr (I + 1 < num_layers) {
      Act::forward(y, y);
      forward_from<I + 1>(y, ws);
    }
  }

  template <std::size_t I>
  void backward_from(const Rows<S, in_features>& x, Workspace& ws, Rows<S, in_features>* dx) {
    auto& dy = std::get<I>(ws.gradients);
    if constexpr (I == 0) {
      std::get<0>(layers).backward(x, dy, dx);
    } else {
      const auto& input = std::get<I - 1>(ws.outputs);
      auto& dinput = std::get<I - 1>(ws.gradients);
      std::get<I>(layers).backward(input, dy, &dinput);
      Act::backward(input, dinput, dinput);
      backward_from<I - 1>(x, ws, dx);
    }
  }
};

}  // namespace gcrl::nn
