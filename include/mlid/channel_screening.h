// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_CHANNEL_SCREENING_H_
#define MLID_CHANNEL_SCREENING_H_

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

#include "mlid/option_fields.h"
#include "mlid/segment.h"

namespace mlid {

/// Failed-channel deletion, before estimation: the stretches of a segment's measured
/// outputs that a failed or clipped sensor produced, found from the samples alone, and
/// their deletion from the segment (Segment::output_used, Segment::deleted). The wild-point
/// gate, which needs a fit's residuals, is not here. Rules and defaults:
/// docs/case-file.md, "Failed-channel deletion".
///
/// What is detected, per output channel z_k, k = 0 ... N-1 (samples already deleted in
/// Segment::output_used are not looked at, and they break runs):
///  - missing: every non-finite sample (NaN, ±inf; a record's empty field reads as NaN);
///  - saturated: every sample at or beyond the given SaturationLimits, and every run of
///    at least L_sat consecutive samples equal to the channel's own largest (or smallest)
///    used value (a sensor or recorder clipping at its range);
///  - stuck: every run of at least L_stuck consecutive samples within `stuck_tolerance`
///    of the run's first sample (a frozen sensor, or a dropout that holds the last value)
///    that is not a quantisation level (below). A channel whose used samples all hold one
///    value is dead: it is one stuck stretch (or one per run of used samples) covering
///    every used sample.
/// A sample is given one reason, in the order missing, saturated, stuck.
///
/// Quantised channels. Recorded channels are quantised, and a slow signal through a
/// coarse converter repeats one value for many samples in normal flight (the ATTAS
/// stall record of Jategaonkar (2015) at 25 Hz holds the yaw rate on one level for 2 s). Two
/// rules keep such channels from being deleted:
///  - the run lengths: L_stuck = max(stuck_samples, L*) and L_sat = max(saturated_samples,
///    L*), where L* is the shortest run the channel's own repeats make improbable. With
///    p0 the fraction of samples that repeat their predecessor and p1 the fraction of
///    repeats followed by another, the expected number of runs of L or more in N samples
///    is N p0 p1^(L-2), and L* is the shortest L for which it is below `run_significance`.
///    p0 and p1 come from the runs shorter than L* (a fixed point from stuck_samples), so
///    that the stretches looked for do not inflate them. A channel without repeats (a
///    noisy analogue channel read at full precision) has L* = 2, so the floors apply.
///  - the levels: in a channel with p0 ≥ 0.01, a run entered and left by steps of at most
///    four times the channel's resolution (its smallest non-zero change between two
///    samples, or stuck_tolerance when larger) is a level of a slow signal, not a frozen
///    sensor. A run next to a missing, deleted or saturated sample, or spanning the whole
///    segment, is frozen.
/// On the reference records (HFB-320 at 10 Hz; ATTAS elevator, aileron, rudder and
/// stall records at 25 Hz) the defaults delete no motion channel, and find the ATTAS radio
/// altimeter dead (it holds one reading, 2517.2 m in the elevator record, throughout).

/// Why samples of a measured output are deleted (the reasons of DeletedSamples).
enum class DeletionReason {
  kMissing,    ///< "missing": non-finite in the record
  kStuck,      ///< "stuck": a run of repeated values, or a dead channel
  kSaturated,  ///< "saturated": at the channel's range (own max/min, or given limits)
  kWild,       ///< "wild": an outlier of the residuals after a fit (not detected here)
  kCaseFile,   ///< "deleted by the case file": a window the user deletes
};

/// The text DeletedSamples::reason holds for `reason` ("missing", "stuck", "saturated",
/// "wild", "deleted by the case file").
const char* ToString(DeletionReason reason);

/// Consecutive samples of one measured output to delete, by sample index.
struct SampleStretch {
  /// Row of Segment::measurements (the model output's index).
  int output = -1;
  /// First sample (0-based) and number of samples (≥ 0; 0 = nothing).
  int first_sample = 0;
  int num_samples = 0;
  DeletionReason reason = DeletionReason::kMissing;

  int last_sample() const { return first_sample + num_samples - 1; }
};

/// The limits of a sensor's range, in the unit of the segment's measurement (the model
/// output's unit: SI unless the model file declares another). A sample at or beyond a
/// limit is saturated. The defaults (±∞) detect nothing.
struct SaturationLimits {
  double lower = -std::numeric_limits<double>::infinity();
  double upper = std::numeric_limits<double>::infinity();
};

/// How the measured outputs are screened (the rules: ScreenChannel above). The defaults
/// are chosen so that a clean channel is not deleted (tests/channel_screening_test.cc
/// simulates noisy and quantised ones and screens the reference flight records): ten
/// identical readings in a row do not happen for a sensor whose noise spans even one
/// quantisation step (the chance of one repeat is then at most about 0.3, of nine in a
/// row below 2e-5), a smooth signal does not dwell at its extreme for five samples, and
/// the channel's own repeat statistics lengthen both runs where it is quantised.
struct ChannelScreeningOptions {
  /// Look for stuck runs and dead channels.
  bool detect_stuck = true;
  /// The shortest run of repeated values that is stuck [samples]; range [2, 1000000].
  /// 10 is 0.1 s at 100 Hz and 0.4 s at 25 Hz. A quantised channel's own repeats make
  /// the run it takes longer (run_significance).
  int stuck_samples = 10;
  /// Samples within this distance of a run's first sample repeat it [measurement unit];
  /// range ≥ 0. 0: only exact repeats, which is what a frozen digital sensor gives.
  double stuck_tolerance = 0.0;
  /// Look for saturated samples (the channel's own max/min, and the given limits).
  bool detect_saturated = true;
  /// The shortest run at the channel's own largest or smallest value that is saturated
  /// [samples]; range [2, 1000000].
  int saturated_samples = 5;
  /// How improbable a run must be, given the channel's own repeats, to be stuck or
  /// saturated: the expected number of runs as long in the segment; range (0, 1). A
  /// quantised channel repeats values in normal flight, so its runs must be longer than
  /// stuck_samples (and saturated_samples) to count: see ScreenChannel.
  double run_significance = 0.01;

  /// False, with a message naming the field, when an option is out of range; *key is
  /// then the option's key (the case file's [[records]] key of the same name).
  bool IsValid(std::string* error, std::string* key) const;
  bool IsValid(std::string* error) const { return IsValid(error, nullptr); }

  /// The fields, their keys, ranges and meanings (option_fields.h).
  template <class Self, class V>
  static void VisitFields(Self& o, V& v) {
    v.Bool("detect_stuck", o.detect_stuck, "look for stuck runs and dead channels");
    v.Integer("stuck_samples", o.stuck_samples, 2, 1000000,
              "shortest run of repeated values that is stuck [samples]");
    v.Number("stuck_tolerance", o.stuck_tolerance, OptionRange::AtLeast(0.0),
             "samples within this distance of a run's first repeat it [measurement unit]");
    v.Bool("detect_saturated", o.detect_saturated,
           "look for runs at the channel's own max/min and samples beyond its limits");
    v.Integer("saturated_samples", o.saturated_samples, 2, 1000000,
              "shortest run at the channel's own max or min that is saturated [samples]");
    v.Number("run_significance", o.run_significance, OptionRange::Open(0.0, 1.0),
             "expected number of runs as long, from the channel's own repeats, below which a "
             "run is stuck or saturated");
  }
};

/// Screens one channel: `values` (N samples) where `used` (N entries, 1 = used; empty =
/// all used) allows. Returns the stretches to delete in sample order, each with
/// `output` as given; stretches of one reason that touch are one stretch. Throws
/// std::invalid_argument for invalid options, limits with lower > upper or a `used` of
/// another length.
std::vector<SampleStretch> ScreenChannel(const Eigen::VectorXd& values,
                                         const ChannelScreeningOptions& options,
                                         const SaturationLimits& limits = {}, int output = 0,
                                         const Eigen::VectorXd& used = Eigen::VectorXd());

/// Screens every measured output of a segment (its samples with output_used 1):
/// ScreenChannel per output, with `limits` per output (ny entries, or empty for none).
/// A segment's measurements are finite, so the stretches are saturated or stuck.
std::vector<SampleStretch> ScreenSegment(const Segment& segment,
                                         const ChannelScreeningOptions& options,
                                         const std::vector<SaturationLimits>& limits = {});

/// The stretch of output `output` that a user deletes: every sample whose time lies in
/// [from_s, to_s] on the segment's time axis [s] (a sample within 1e-6 Δt of an end
/// counts as inside, so that 12.0 meets a sample stored as 11.9999999999). The defaults
/// delete the whole channel. num_samples is 0 when no sample lies in the window (a
/// window in another piece of a split record). Reason kCaseFile. Throws InputError
/// naming the segment when from_s > to_s or either is NaN, or `output` is not one of the
/// segment's outputs.
SampleStretch DeletionWindow(const Segment& segment, int output,
                             double from_s = -std::numeric_limits<double>::infinity(),
                             double to_s = std::numeric_limits<double>::infinity());

/// Deletes `stretches` from a segment: output_used (sized ny × N of ones first when
/// empty) and the measurement are set to 0 at each of their samples that is still used,
/// and those samples are added to `deleted` with the channel's name from
/// `output_channels` (the record channel of each model output, ny entries). Samples
/// already deleted keep their first reason, so the samples of `deleted` add up to the
/// zeros of output_used. The newly deleted samples of one output and reason form
/// contiguous stretches, merged with an entry of `deleted` of the same output and reason
/// that they touch; `deleted` is kept ordered by output and time. A stretch that deletes
/// every sample of an output adds a warning to the segment (that output then carries no
/// information, and its noise variance cannot be estimated). Throws std::invalid_argument
/// for a stretch outside the segment.
void ApplyDeletions(const std::vector<SampleStretch>& stretches,
                    const std::vector<std::string>& output_channels, Segment* segment);

}  // namespace mlid

#endif  // MLID_CHANNEL_SCREENING_H_
