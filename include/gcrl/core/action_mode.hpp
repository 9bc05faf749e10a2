// How a discrete policy picks its action: the argmax of its logits, or a draw from their softmax.
#pragma once

namespace gcrl {

enum class ActionMode { Greedy, Sample };

}  // namespace gcrl
