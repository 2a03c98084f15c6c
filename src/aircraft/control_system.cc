// SPDX-License-Identifier: Apache-2.0
#include "mlid/aircraft/control_system.h"

#include <algorithm>
#include <cmath>
#include <set>
#include <sstream>

#include "mlid/error.h"

namespace mlid {
namespace aircraft {
namespace {

double Sign(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0); }

std::string Where(const ControlChannelOptions& o) { return "control channel '" + o.name + "'"; }

}  // namespace

bool ControlChannelOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = "control channel '" + name + "': " + m;
    return false;
  };
  auto non_negative = [](double v) { return std::isfinite(v) && v >= 0.0; };
  if (!non_negative(breakout)) return fail("breakout must be finite and >= 0");
  if (!non_negative(friction)) return fail("friction must be finite and >= 0");
  if (!non_negative(stiction)) return fail("stiction must be finite and >= 0");
  if (stiction > 0.0 && stiction < friction) {
    return fail("stiction must be 0 (equal to friction) or >= friction");
  }
  if (!non_negative(deadzone)) return fail("deadzone must be finite and >= 0");
  if (!std::isfinite(gearing) || gearing == 0.0) return fail("gearing must be finite and != 0");
  if (!std::isfinite(surface_offset)) return fail("surface_offset must be finite");
  if (!non_negative(time_delay_s)) return fail("time_delay_s must be finite and >= 0");
  if (!non_negative(actuator_time_constant_s)) {
    return fail("actuator_time_constant_s must be finite and >= 0");
  }
  if (!(rate_limit > 0.0)) return fail("rate_limit must be > 0 (+inf for none)");
  if (std::isnan(position_min) || std::isnan(position_max) || !(position_min < position_max)) {
    return fail("position_min must be < position_max (±inf for none)");
  }
  return true;
}

ControlChannel::ControlChannel(ControlChannelOptions options) : options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw InputError(error);
  Reset(0.0);
}

double ControlChannel::Breakout(double input) const {
  const double b = options_.breakout;
  return std::abs(input) <= b ? 0.0 : input - b * Sign(input);
}

// Quasi-static massless stick on a centring spring (stick position measured in the
// force it takes to hold it there): it stays put while |F − x| is within the
// friction force and otherwise slides so that |F − x| equals the Coulomb force.
double ControlChannel::Friction(double force) {
  const double coulomb = options_.friction;
  const double stiction = options_.stiction > 0.0 ? options_.stiction : coulomb;
  if (coulomb == 0.0 && stiction == 0.0) {
    stick_ = force;
    return stick_;
  }
  const double excess = force - stick_;
  const int direction = excess > 0.0 ? 1 : (excess < 0.0 ? -1 : 0);
  const bool keeps_sliding = sliding_ && direction == slide_direction_;
  const double threshold = keeps_sliding ? coulomb : stiction;
  if (std::abs(excess) > threshold) {
    stick_ = force - coulomb * direction;
    sliding_ = true;
    slide_direction_ = direction;
  } else {
    sliding_ = false;
    slide_direction_ = 0;
  }
  return stick_;
}

double ControlChannel::Deadzone(double position) const {
  const double w = options_.deadzone;
  return std::abs(position) <= w ? 0.0 : position - w * Sign(position);
}

double ControlChannel::Delay(double command) {
  const double tau = options_.time_delay_s;
  if (tau == 0.0) return command;
  delay_line_.emplace_back(time_s_, command);
  const double query = time_s_ - tau;
  // Times are sums of steps: snap to a stored sample within rounding so that a delay
  // of whole steps returns stored values exactly.
  const double snap = 1e-9 * std::max(tau, 1e-6);
  while (delay_line_.size() >= 2 && delay_line_[1].first <= query + snap) {
    delay_line_.pop_front();
  }
  const auto& [t0, c0] = delay_line_.front();
  if (query <= t0 + snap || delay_line_.size() == 1) return c0;
  const auto& [t1, c1] = delay_line_[1];
  const double w = (query - t0) / (t1 - t0);
  return c0 + w * (c1 - c0);
}

double ControlChannel::Actuator(double command, double dt) {
  const double lag = options_.actuator_time_constant_s;
  const double s0 = surface_;
  double s1 = command;
  if (lag > 0.0) {
    // T ṡ = c − s with c linear from previous_command_ to command over the step.
    // expm1 keeps 1 − e accurate when the step is much shorter than the lag.
    const double one_minus_e = -std::expm1(-dt / lag);
    const double c0 = previous_command_;
    s1 = (1.0 - one_minus_e) * s0 + one_minus_e * c0 +
         (command - c0) * (1.0 - lag / dt * one_minus_e);
  }
  previous_command_ = command;
  const double max_change = options_.rate_limit * dt;
  rate_limited_ = std::abs(s1 - s0) > max_change;
  if (rate_limited_) s1 = s0 + max_change * Sign(s1 - s0);
  const double clamped = std::clamp(s1, options_.position_min, options_.position_max);
  position_limited_ = clamped != s1;
  surface_ = clamped;
  return surface_;
}

double ControlChannel::Reset(double pilot_input) {
  if (!std::isfinite(pilot_input)) {
    throw InputError(Where(options_) + ": the initial pilot input is not finite");
  }
  time_s_ = 0.0;
  stick_ = Breakout(pilot_input);
  sliding_ = false;
  slide_direction_ = 0;
  const double command = options_.gearing * Deadzone(stick_) + options_.surface_offset;
  delay_line_.clear();
  if (options_.time_delay_s > 0.0) delay_line_.emplace_back(0.0, command);
  delayed_command_ = command;
  previous_command_ = command;
  surface_ = std::clamp(command, options_.position_min, options_.position_max);
  position_limited_ = surface_ != command;
  rate_limited_ = false;
  return surface_;
}

double ControlChannel::Step(double pilot_input, double dt) {
  if (!std::isfinite(pilot_input)) {
    std::ostringstream m;
    m << Where(options_) << ": pilot input is not finite at t = " << time_s_ + dt << " s";
    throw InputError(m.str());
  }
  if (!(dt > 0.0) || !std::isfinite(dt)) {
    std::ostringstream m;
    m << Where(options_) << ": time step must be finite and > 0, got " << dt;
    throw InputError(m.str());
  }
  time_s_ += dt;
  const double stick = Friction(Breakout(pilot_input));
  const double command = options_.gearing * Deadzone(stick) + options_.surface_offset;
  delayed_command_ = Delay(command);
  return Actuator(delayed_command_, dt);
}

Eigen::VectorXd ApplyControlChannel(const ControlChannelOptions& options,
                                    const Eigen::VectorXd& time_s,
                                    const Eigen::VectorXd& pilot_input) {
  if (time_s.size() != pilot_input.size()) {
    std::ostringstream m;
    m << Where(options) << ": " << pilot_input.size() << " pilot inputs for " << time_s.size()
      << " times";
    throw InputError(m.str());
  }
  ControlChannel channel(options);
  Eigen::VectorXd surface(time_s.size());
  if (time_s.size() == 0) return surface;
  auto check = [&](int k) {
    if (!std::isfinite(pilot_input[k]) || !std::isfinite(time_s[k])) {
      std::ostringstream m;
      m << Where(options) << ": sample " << k + 1 << " (t = " << time_s[k]
        << " s): pilot input or time is not finite";
      throw InputError(m.str());
    }
  };
  check(0);
  surface[0] = channel.Reset(pilot_input[0]);
  for (int k = 1; k < time_s.size(); ++k) {
    check(k);
    const double dt = time_s[k] - time_s[k - 1];
    if (!(dt > 0.0)) {
      std::ostringstream m;
      m << Where(options) << ": sample " << k + 1 << ": time " << time_s[k]
        << " s does not increase from " << time_s[k - 1] << " s";
      throw InputError(m.str());
    }
    surface[k] = channel.Step(pilot_input[k], dt);
  }
  return surface;
}

bool ControlSystemOptions::IsValid(std::string* error) const {
  std::set<std::string> surfaces;
  for (const auto& c : channels) {
    if (!c.IsValid(error)) return false;
    if (!c.surface_channel.empty() && !surfaces.insert(c.surface_channel).second) {
      if (error) {
        *error = "control channel '" + c.name + "': surface_channel '" + c.surface_channel +
                 "' is written by another channel too";
      }
      return false;
    }
  }
  return true;
}

Record ApplyControlSystem(const ControlSystemOptions& options, const Record& pilot_record) {
  std::string error;
  if (!options.IsValid(&error)) throw InputError(error);
  Record out = pilot_record;
  for (const auto& c : options.channels) {
    const std::string where = pilot_record.source() + ": " + Where(c);
    if (c.pilot_channel.empty() || c.surface_channel.empty()) {
      throw InputError(where + ": pilot_channel and surface_channel must be named");
    }
    if (!pilot_record.HasChannel(c.pilot_channel)) {
      // values() names the record and lists the channels that exist.
      try {
        pilot_record.values(c.pilot_channel);
      } catch (const InputError& e) {
        throw InputError(where + ": pilot_channel: " + e.what());
      }
    }
    if (out.HasChannel(c.surface_channel)) {
      throw InputError(where + ": surface_channel '" + c.surface_channel +
                       "' exists in the record already");
    }
    Channel surface;
    surface.name = c.surface_channel;
    surface.si_unit = "rad";
    try {
      surface.values =
          ApplyControlChannel(c, pilot_record.time_s(), pilot_record.values(c.pilot_channel));
    } catch (const InputError& e) {
      throw InputError(pilot_record.source() + ": channel '" + c.pilot_channel + "': " + e.what());
    }
    out.AddChannel(std::move(surface));
  }
  return out;
}

}  // namespace aircraft
}  // namespace mlid
