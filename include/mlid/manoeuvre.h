// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_MANOEUVRE_H_
#define MLID_MANOEUVRE_H_

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

#include "mlid/record.h"

namespace mlid {

/// A test input about a trim value, as flown in flight-test manoeuvres (Klein &
/// Morelli 2006, ch. 9; Jategaonkar 2015, ch. 2). Times in seconds, amplitude in the
/// input's SI unit (rad for surfaces).
struct InputSignal {
  enum class Shape {
    kConstant,  ///< trim only
    kStep,      ///< +A from start_s on
    kPulse,     ///< +A for pulse_s
    kDoublet,   ///< +A for pulse_s, then −A for pulse_s
    k3211,      ///< +A 3Δ, −A 2Δ, +A Δ, −A Δ with Δ = pulse_s
    kSweep,     ///< A sin(φ(t)), frequency rising linearly (or exponentially) from
                ///< sweep_start_hz to sweep_end_hz over sweep_duration_s
    kSine,      ///< sinusoidal stick pumping: A sin(2π f τ) for sine_cycles cycles of
                ///< f = sine_frequency_hz, then trim
    kRampHold,  ///< ramp from trim to trim + A over ramp_s, hold for hold_s, ramp back
                ///< over ramp_s (hold_s = +inf: hold to the end)
  };
  Shape shape = Shape::kConstant;
  double trim = 0.0;
  double amplitude = 0.0;
  double start_s = 1.0;
  /// Δ of step-like shapes; range > 0.
  double pulse_s = 1.0;
  double sweep_start_hz = 0.1;
  double sweep_end_hz = 2.0;
  double sweep_duration_s = 20.0;
  bool sweep_exponential = false;
  /// f of kSine [Hz]; range > 0.
  double sine_frequency_hz = 0.5;
  /// Number of cycles of kSine; range > 0 (whole cycles end at trim).
  double sine_cycles = 3.0;
  /// Ramp time of kRampHold [s]; range ≥ 0 (0: a step).
  double ramp_s = 1.0;
  /// Hold time of kRampHold at trim + A [s]; range ≥ 0, +inf = to the end.
  double hold_s = std::numeric_limits<double>::infinity();

  /// False, with a message naming the field, when out of range.
  bool IsValid(std::string* error) const;
};

/// Parses "constant", "step", "pulse", "doublet", "3211", "sweep", "sine" (also
/// "stick-pumping") and "ramp-hold"; false when unknown.
bool ParseShape(const std::string& text, InputSignal::Shape* shape);
const char* ToString(InputSignal::Shape shape);

/// The signal at each time [s] (time from the start of the manoeuvre).
Eigen::VectorXd GenerateSignal(const InputSignal& signal, const Eigen::VectorXd& time_s);

/// Relative peak factor of a signal, RPF = (max u − min u) / (2 √2 rms(u)), with the rms
/// taken about zero (Morelli 2003, eq. 3). It is 1 for a single sinusoid and measures how
/// much amplitude a signal needs for its energy: lower is better for identification
/// inputs. NaN for fewer than two samples or an all-zero signal.
double RelativePeakFactor(const Eigen::VectorXd& signal);

/// Orthogonal optimised multisine inputs (Morelli, "Multiple input design for real-time
/// parameter estimation in the frequency domain", IFAC SYSID 2003; Klein & Morelli 2006,
/// §9.4). Each input j is a sum of harmonics of the fundamental 1/T,
///
///   u_j(t) = Σ_{k ∈ K_j} a_k cos(2π k t / T + φ_k),   0 ≤ t − start ≤ cycles · T,
///
/// and zero elsewhere. The harmonics k with f_min ≤ k/T ≤ f_max are dealt out to the
/// inputs in turn (k_1 → input 1, k_2 → input 2, …), so the sets K_j are disjoint and the
/// inputs are mutually orthogonal over every whole period. All components of an input
/// have the same amplitude (a flat power spectrum). Phases start at Schroeder's values
/// φ_i = −π i (i − 1) / M_j (Schroeder 1970, i = 1…M_j the component's place in K_j)
/// and are then optimised to minimise the relative peak factor: NLopt's L-BFGS on
/// the smooth surrogate ‖u‖_p / ‖u‖_2 with p = 8, 32, 128 in turn, keeping the result
/// only when its true relative peak factor is below Schroeder's. Finally each input is
/// shifted in time to its zero crossing of smallest slope, so that it starts and ends at
/// zero (Morelli 2003), and scaled so that its peak |u_j| equals the requested amplitude.
struct MultisineOptions {
  /// Number of inputs (m); range ≥ 1.
  int num_inputs = 1;
  /// T: fundamental period [s]; the frequency resolution is 1/T. Range > 0.
  double period_s = 20.0;
  /// f_min, f_max: band of the harmonics [Hz]; 0 < f_min ≤ f_max, and the band must hold
  /// at least one harmonic k/T per input.
  double min_frequency_hz = 0.1;
  double max_frequency_hz = 1.5;
  /// Peak amplitude |u_j|max of each input in its SI unit; empty = 1 for all, else one
  /// entry per input, each finite and > 0.
  std::vector<double> amplitudes;
  /// Optimise the phases (true) or keep Schroeder's (false).
  bool optimise_phases = true;
  /// Objective evaluations allowed per input and stage of the optimisation; range ≥ 1.
  int max_evaluations = 2000;
  /// Samples per period of the grid on which peaks are found; 0 = 32 per period of the
  /// highest harmonic, at least 512. Range 0 or ≥ 4 · highest harmonic.
  int grid_samples = 0;

  /// False, with a message naming the field, when out of range.
  bool IsValid(std::string* error) const;
};

/// One input of a multisine design.
struct MultisineInput {
  /// Harmonic numbers k (frequency k / T), ascending.
  std::vector<int> harmonics;
  /// a_k (one per harmonic), in the input's SI unit.
  Eigen::VectorXd amplitudes;
  /// φ_k [rad] (one per harmonic), after optimisation and the shift to a zero start.
  Eigen::VectorXd phases_rad;
  /// Relative peak factor with Schroeder's phases and with the final phases.
  double schroeder_peak_factor = 0.0;
  double peak_factor = 0.0;
};

/// The result of DesignMultisine.
struct MultisineDesign {
  double period_s = 0.0;
  std::vector<MultisineInput> inputs;
  /// Objective evaluations used by the optimisation, all inputs together.
  int evaluations = 0;
};

/// Designs the multisine; throws InputError naming the field when options are invalid.
MultisineDesign DesignMultisine(const MultisineOptions& options);

/// The inputs at each time (rows: inputs, columns: samples), trim excluded: u_j(t −
/// t_0 − start_s) for t − t_0 − start_s in [0, cycles · T], 0 elsewhere (t_0 = time_s[0]).
/// `cycles` > 0.
Eigen::MatrixXd GenerateMultisine(const MultisineDesign& design, const Eigen::VectorXd& time_s,
                                  double start_s = 1.0, double cycles = 1.0);

/// Named multi-input programmes of a fidelity test (Part 60 / ICAO 9625 test guide
/// manoeuvres), as open-loop input schedules about a trim point. Each produces the four
/// channels elevator, aileron, rudder and throttle; channels a programme does not move
/// stay at trim.
enum class Programme {
  /// Throttle from trim up by throttle_change over throttle_ramp_s, then held; elevator,
  /// aileron, rudder at trim. In flight the pilot holds altitude with the elevator, a
  /// closed loop this schedule does not contain: fly it through a pilot model or
  /// replace the elevator by the recorded one.
  kLevelAcceleration,
  /// As kLevelAcceleration with the throttle reduced by throttle_change.
  kLevelDeceleration,
  /// Rudder ramped to rudder_amplitude_rad over ramp_s, held for hold_s and ramped back,
  /// with the aileron moving by aileron_per_rudder × the rudder change (the cross control
  /// that holds the wings level); elevator and throttle at trim.
  kSteadyHeadingSideslip,
  /// Aileron pulses alternating in sign: +A for roll_pulse_s/2 (wings level to a bank),
  /// then `reversals` pulses of ∓A for roll_pulse_s (bank to the opposite bank), and a
  /// last half pulse back to wings level, each followed by bank_hold_s at trim. The
  /// aileron's integral is zero, so a pure roll integrator ends wings level.
  kBankToBank,
};

/// Parses "level-acceleration", "level-deceleration", "steady-heading-sideslip",
/// "bank-to-bank"; false when unknown (*programme untouched).
bool ParseProgramme(const std::string& text, Programme* programme);
const char* ToString(Programme programme);

struct ProgrammeOptions {
  Programme programme = Programme::kBankToBank;
  /// Names of the output channels.
  std::string elevator_channel = "de";
  std::string aileron_channel = "da";
  std::string rudder_channel = "dr";
  std::string throttle_channel = "throttle";
  /// Trim values [rad] and throttle [1, range 0…1].
  double elevator_trim_rad = 0.0;
  double aileron_trim_rad = 0.0;
  double rudder_trim_rad = 0.0;
  double throttle_trim = 0.5;
  /// Start of the programme after the first sample [s]; finite.
  double start_s = 1.0;
  /// Level acceleration / deceleration: change of throttle [1], > 0, with the trim plus
  /// or minus it inside [0, 1]; ramp time [s], ≥ 0 (0: a step).
  double throttle_change = 0.3;
  double throttle_ramp_s = 2.0;
  /// Steady-heading sideslip: rudder change [rad] (finite, ≠ 0), signed aileron-to-rudder
  /// ratio [rad/rad] (finite), ramp and hold times [s] (≥ 0 and > 0).
  double rudder_amplitude_rad = 0.1;
  double aileron_per_rudder = -0.5;
  double ramp_s = 3.0;
  double hold_s = 10.0;
  /// Bank-to-bank: aileron change [rad] (finite, ≠ 0), full pulse [s] (> 0), hold after
  /// each pulse [s] (≥ 0), number of bank reversals (≥ 0).
  double aileron_amplitude_rad = 0.1;
  double roll_pulse_s = 2.0;
  double bank_hold_s = 5.0;
  int reversals = 2;

  /// False, with a message naming the field, when a field the programme uses is out of
  /// range or two channel names coincide.
  bool IsValid(std::string* error) const;
};

/// Time from the start of the programme to its end [s] (the last change of any input).
double ProgrammeDuration(const ProgrammeOptions& options);

/// The programme on `time_s` (measured from its first sample) as a record named
/// "programme:<name>", with the four channels (SI units "rad" and "1") and metadata
/// "programme". Throws InputError naming the field when the options are invalid.
Record GenerateProgramme(const ProgrammeOptions& options, const Eigen::VectorXd& time_s);

}  // namespace mlid

#endif  // MLID_MANOEUVRE_H_
