// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_AIRCRAFT_CONTROL_SYSTEM_H_
#define MLID_AIRCRAFT_CONTROL_SYSTEM_H_

#include <Eigen/Core>
#include <deque>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "mlid/record.h"

namespace mlid {
namespace aircraft {

/// One channel of a reversible or fly-by-wire control system between the pilot's
/// input and a control surface (docs/control-system.md). The pilot input passes, in
/// this order, through
///
///   1. breakout      b(F) = 0 for |F| ≤ F_b, F − F_b sign F otherwise    (pilot units)
///   2. friction      a massless spring-centred stick with Coulomb friction F_c and
///                    static friction (stiction) F_s ≥ F_c: a play operator of half-width
///                    F_c that, once at rest, breaks away only when the force exceeds F_s
///   3. deadzone      d(x) = 0 for |x| ≤ w, x − w sign x otherwise          (pilot units)
///   4. gearing       c = G d + c_0                                        (surface units)
///   5. time delay    c_τ(t) = c(t − τ), exact for τ a multiple of the step, linearly
///                    interpolated otherwise
///   6. actuator      first-order lag T ṡ = c_τ − s (exact for a command linear over the
///                    step), rate limit |ṡ| ≤ ṡ_max, position limits s_min ≤ s ≤ s_max
///
/// Every effect is off at its default, so the default channel is the identity and each
/// effect can be switched on alone to fly a simulator with and without it. "Pilot
/// units" are whatever the pilot input is (stick force in N, stick position in m or
/// rad, or a normalised command); the surface is in the surface's SI unit (rad).
/// References: McRuer, Ashkenas & Graham, Aircraft Dynamics and Automatic Control
/// (1973), ch. 8 (feel system, breakout, friction); Hodgkinson, Aircraft Handling
/// Qualities (1999), ch. 9 (time delay, rate limiting).
struct ControlChannelOptions {
  /// Name used in messages and reports ("elevator").
  std::string name = "channel";
  /// Record channel read as the pilot input by ApplyControlSystem ("Fes", "stick_x").
  std::string pilot_channel;
  /// Record channel written as the surface by ApplyControlSystem ("de").
  std::string surface_channel;

  /// F_b: breakout [pilot units]; nothing reaches the stick until |input| > F_b. ≥ 0,
  /// 0 = off.
  double breakout = 0.0;
  /// F_c: Coulomb friction of the stick [pilot units]; the stick does not move while
  /// the force differs from its spring force by at most F_c. ≥ 0, 0 = off.
  double friction = 0.0;
  /// F_s: static friction (stiction) [pilot units]; a stick at rest breaks away only
  /// when the force difference exceeds F_s, then slides with F_c. 0 = equal to F_c
  /// (pure Coulomb); otherwise F_s ≥ F_c.
  double stiction = 0.0;
  /// w: half-width of the deadzone on stick position [pilot units]. ≥ 0, 0 = off.
  double deadzone = 0.0;
  /// G: gearing [surface unit per pilot unit]; finite, ≠ 0. Default 1.
  double gearing = 1.0;
  /// c_0: surface command at zero pilot input (rigging offset) [surface unit]; finite.
  double surface_offset = 0.0;
  /// τ: pure time delay of the surface command [s]. ≥ 0, 0 = off.
  double time_delay_s = 0.0;
  /// T: time constant of the first-order actuator [s]. ≥ 0, 0 = off (no lag).
  double actuator_time_constant_s = 0.0;
  /// ṡ_max: rate limit of the surface [surface unit / s]. > 0, +inf = off.
  double rate_limit = std::numeric_limits<double>::infinity();
  /// s_min, s_max: position limits of the surface [surface unit]; s_min < s_max,
  /// ±inf = off.
  double position_min = -std::numeric_limits<double>::infinity();
  double position_max = std::numeric_limits<double>::infinity();

  /// False, with a message naming the channel and the field in *error (may be null),
  /// when a field is outside its range.
  bool IsValid(std::string* error) const;
};

/// A stateful stepper of one control channel. Construct, Reset at the initial pilot
/// input (the channel starts in equilibrium there), then Step once per sample.
class ControlChannel {
 public:
  /// Throws InputError naming the channel and field when the options are invalid.
  explicit ControlChannel(ControlChannelOptions options);

  const ControlChannelOptions& options() const { return options_; }

  /// Puts the channel in equilibrium at a constant pilot input: the stick at rest
  /// where the input holds it, the delay line filled with the resulting command and
  /// the actuator at that command (clamped to the position limits). Returns the
  /// surface position. Throws InputError when the input is not finite.
  double Reset(double pilot_input = 0.0);

  /// Advances by dt [s] (> 0) to a new sample whose pilot input is `pilot_input`,
  /// and returns the surface position there. Between samples the pilot input is
  /// taken as linear. Throws InputError naming the channel when the input or dt is
  /// not finite or dt ≤ 0.
  double Step(double pilot_input, double dt);

  /// Stick output after breakout and friction [pilot units], at the last sample.
  double stick() const { return stick_; }
  /// Surface command after gearing and delay, before the actuator, at the last sample.
  double delayed_command() const { return delayed_command_; }
  /// Surface position at the last sample.
  double surface() const { return surface_; }
  /// True when the last step was limited by the rate limit / the position limits.
  bool rate_limited() const { return rate_limited_; }
  bool position_limited() const { return position_limited_; }
  /// Time since Reset [s].
  double time_s() const { return time_s_; }

 private:
  double Breakout(double input) const;
  double Friction(double force);
  double Deadzone(double position) const;
  double Delay(double command);
  double Actuator(double command, double dt);

  ControlChannelOptions options_;
  double stick_ = 0.0;
  bool sliding_ = false;  // friction: the stick slid during the last step
  int slide_direction_ = 0;
  double previous_command_ = 0.0;  // actuator input at the previous sample
  double delayed_command_ = 0.0;
  double surface_ = 0.0;
  bool rate_limited_ = false;
  bool position_limited_ = false;
  double time_s_ = 0.0;
  std::deque<std::pair<double, double>> delay_line_;  // (time, command), time ascending
};

/// Runs one channel over a whole time history: Reset at pilot_input[0], then Step to
/// each later sample. `time_s` strictly increasing, same length as `pilot_input`.
/// Throws InputError naming the channel and the 1-based sample for a non-finite
/// input or a time axis that does not increase.
Eigen::VectorXd ApplyControlChannel(const ControlChannelOptions& options,
                                    const Eigen::VectorXd& time_s,
                                    const Eigen::VectorXd& pilot_input);

/// The control system of an aircraft: one channel per surface.
struct ControlSystemOptions {
  std::vector<ControlChannelOptions> channels;
  /// False, with a message naming the channel and field, when a channel is invalid or
  /// two channels write the same surface channel.
  bool IsValid(std::string* error) const;
};

/// Flies a record of pilot inputs through the control system: for each channel reads
/// `pilot_channel` and adds `surface_channel` (SI unit "rad") to a copy of the record.
/// Throws InputError naming the record's source and the channel when a pilot channel
/// is missing, a surface channel exists already, a sample is not finite (naming the
/// 1-based sample) or the options are invalid.
Record ApplyControlSystem(const ControlSystemOptions& options, const Record& pilot_record);

}  // namespace aircraft
}  // namespace mlid

#endif  // MLID_AIRCRAFT_CONTROL_SYSTEM_H_
