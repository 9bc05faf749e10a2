// A hand driven through a mocap body and a weld, the way multiworld's Sawyer tasks move their
// end effector (the pusher and the door share it). An action moves the hand by at most
// `step` per axis; the mocap target slides there at constant speed over the frame-skip
// physics steps, and the hand follows it through the weld's soft constraint.
//
// Two details make "the hand moves at most `step` per axis per environment step" hold with
// contacts in the way, and the full `step` in free motion:
// - Each step starts from where the hand is, not from where the target was. A hand blocked
//   by the puck or the door does not wind its target up, so it cannot leap when it slips free.
// - MuJoCo's weld damps the hand's absolute velocity (a mocap body has no velocity), so under
//   a target moving at speed v the hand trails by v * b / k, the ratio of the reference
//   damping to stiffness (2 * timeconst * dampratio^2 at constant impedance). The target leads
//   by that much, less one physics step (the force at step i acts on the position of step
//   i - 1), so in steady motion the hand sits exactly on the commanded path. From rest it
//   approaches that path from behind without crossing it (critical damping).
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <cassert>

namespace gcrl::env::detail {

// The lead time of the target for the weld `weld` (see above), read from the model so the
// MJCF stays the one place that sets the weld's constants.
inline double weld_lead_time(const mjModel* model, int weld) {
  assert(weld >= 0 && weld < model->neq && model->eq_type[weld] == mjEQ_WELD);
  const mjtNum* solref = model->eq_solref + mjNREF * weld;
  [[maybe_unused]] const mjtNum* solimp = model->eq_solimp + mjNIMP * weld;
  assert(solref[0] > 0 && solimp[0] == solimp[1]);  // positive time constant, constant impedance
  return 2.0 * solref[0] * solref[1] * solref[1] - model->opt.timestep;
}

// Moves the mocap target of the hand from `start` to `end` (world coordinates of the first
// `Axes` axes, at constant speed) over `frame_skip` physics steps, with the weld's lead.
template <int Axes>
void drive_mocap_hand(const mjModel* model, mjData* data, int mocap, const std::array<double, Axes>& start,
                      const std::array<double, Axes>& end, int frame_skip, double lead_time) {
  mjtNum* target = data->mocap_pos + 3 * mocap;
  const double duration = frame_skip * model->opt.timestep;
  std::array<double, Axes> lead{};
  for (int axis = 0; axis < Axes; ++axis) lead[axis] = (end[axis] - start[axis]) * lead_time / duration;
  for (int i = 1; i <= frame_skip; ++i) {
    const double fraction = static_cast<double>(i) / frame_skip;
    for (int axis = 0; axis < Axes; ++axis) {
      target[axis] = start[axis] + fraction * (end[axis] - start[axis]) + lead[axis];
    }
    mj_step(model, data);
  }
}

}  // namespace gcrl::env::detail
