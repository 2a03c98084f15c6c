// SPDX-License-Identifier: Apache-2.0
#include "mlid/channel_screening.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <tuple>
#include <utility>

#include "mlid/error.h"

namespace mlid {
namespace {

// Per-sample reasons of one channel while it is screened: a sample is given the first
// reason that finds it.
enum class Mark { kClean, kUnused, kMissing, kSaturated, kStuck };

DeletionReason ReasonOf(Mark m) {
  switch (m) {
    case Mark::kMissing:
      return DeletionReason::kMissing;
    case Mark::kSaturated:
      return DeletionReason::kSaturated;
    default:
      return DeletionReason::kStuck;
  }
}

// Calls `run(first, length)` for every maximal run of clean samples in which each sample
// after the first `continues(first, k)` the run.
template <class Continues, class Run>
void ForEachRun(const std::vector<Mark>& marks, Continues&& continues, Run&& run) {
  const int n = static_cast<int>(marks.size());
  int k = 0;
  while (k < n) {
    if (marks[k] != Mark::kClean) {
      ++k;
      continue;
    }
    int end = k + 1;
    while (end < n && marks[end] == Mark::kClean && continues(k, end)) ++end;
    run(k, end - k);
    k = end;
  }
}

struct RunStatistics {
  int improbable_length = 0;
  double repeat_fraction = 0.0;  // p0, from the runs shorter than improbable_length
};

// The shortest run of repeated values, at least `floor`, that the channel's own repeats
// make improbable. A quantised channel repeats values in normal flight; a run of L repeats
// is modelled as a Markov chain: P(repeat) = p0 per sample and P(repeat | repeat) = p1,
// so that a segment of n samples is expected to hold n p0 p1^(L-2) runs of L or more.
// The answer is the shortest L whose expectation is below `significance`. p0 and p1 are
// estimated from the runs shorter than the answer (so that the failed stretches being
// looked for do not inflate them), by a fixed-point iteration from `floor`: each pass
// counts more runs, so the length only grows, and it stops when it does not.
RunStatistics ImprobableRunLength(const std::vector<int>& runs, int floor, double significance) {
  double samples = 0.0;
  for (const int length : runs) samples += length;
  RunStatistics stats{floor, 0.0};
  int& threshold = stats.improbable_length;
  for (int pass = 0; pass < 100; ++pass) {
    double counted = 0.0, repeats = 0.0, repeats_after_repeat = 0.0;
    for (const int length : runs) {
      if (length >= threshold) continue;
      counted += length;
      repeats += length - 1;
      repeats_after_repeat += std::max(length - 2, 0);
    }
    if (repeats == 0.0 || counted == 0.0) return stats;
    const double p0 = repeats / counted;
    stats.repeat_fraction = p0;
    const double p1 = repeats_after_repeat / repeats;
    int needed = 3;  // p1 = 0: no run of 3 is expected
    if (p1 > 0.0) {
      const double expected_pairs = samples * p0;
      needed = expected_pairs <= significance
                   ? 2
                   : 2 + static_cast<int>(
                             std::ceil(std::log(significance / expected_pairs) / std::log(p1)));
    }
    if (needed <= threshold) return stats;
    threshold = needed;
  }
  return stats;
}

// Marks the runs of `length` >= `threshold` found by ForEachRun for which `keep(first,
// length)` holds.
template <class Continues, class Keep>
void MarkRuns(std::vector<Mark>* marks, Mark mark, int threshold, Continues&& continues,
              Keep&& keep) {
  std::vector<std::pair<int, int>> found;
  ForEachRun(*marks, continues, [&](int first, int length) {
    if (length >= threshold && keep(first, length)) found.emplace_back(first, length);
  });
  for (const auto& [first, length] : found) {
    std::fill(marks->begin() + first, marks->begin() + first + length, mark);
  }
}

}  // namespace

const char* ToString(DeletionReason reason) {
  switch (reason) {
    case DeletionReason::kMissing:
      return "missing";
    case DeletionReason::kStuck:
      return "stuck";
    case DeletionReason::kSaturated:
      return "saturated";
    case DeletionReason::kWild:
      return "wild";
    case DeletionReason::kCaseFile:
      return "deleted by the case file";
  }
  return "?";
}

bool ChannelScreeningOptions::IsValid(std::string* error, std::string* key) const {
  return ValidateFields(*this, error, key);
}

std::vector<SampleStretch> ScreenChannel(const Eigen::VectorXd& values,
                                         const ChannelScreeningOptions& options,
                                         const SaturationLimits& limits, int output,
                                         const Eigen::VectorXd& used) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("ScreenChannel: " + error);
  if (!(limits.lower <= limits.upper)) {
    throw std::invalid_argument("ScreenChannel: saturation limits with lower > upper");
  }
  const int n = static_cast<int>(values.size());
  if (used.size() != 0 && used.size() != n) {
    throw std::invalid_argument("ScreenChannel: " + std::to_string(used.size()) +
                                " use flags for " + std::to_string(n) + " samples");
  }
  std::vector<Mark> marks(n, Mark::kClean);
  double lowest = std::numeric_limits<double>::infinity();
  double highest = -lowest;
  int clean = 0;
  for (int k = 0; k < n; ++k) {
    if (used.size() != 0 && used[k] == 0.0) {
      marks[k] = Mark::kUnused;
    } else if (!std::isfinite(values[k])) {
      marks[k] = Mark::kMissing;
    } else if (options.detect_saturated &&
               (values[k] <= limits.lower || values[k] >= limits.upper)) {
      marks[k] = Mark::kSaturated;
    } else {
      lowest = std::min(lowest, values[k]);
      highest = std::max(highest, values[k]);
      ++clean;
    }
  }
  if (options.detect_stuck && clean >= 2 && lowest == highest) {
    // Dead: every remaining sample holds one value.
    for (Mark& m : marks) {
      if (m == Mark::kClean) m = Mark::kStuck;
    }
  }
  // Runs of repeats within the tolerance of their first sample (not of their neighbour,
  // so that a slow drift is not taken for a frozen value), and their improbable length.
  auto repeats = [&](int start, int k) {
    return std::abs(values[k] - values[start]) <= options.stuck_tolerance;
  };
  auto improbable = [&](int floor) {
    std::vector<int> runs;
    ForEachRun(marks, repeats, [&runs](int, int length) { runs.push_back(length); });
    return ImprobableRunLength(runs, floor, options.run_significance);
  };
  if (options.detect_saturated && clean >= 2 && lowest < highest) {
    // Runs at the channel's own extremes: exact equality, as a clipping converter gives.
    const int threshold = improbable(options.saturated_samples).improbable_length;
    for (const double extreme : {highest, lowest}) {
      MarkRuns(
          &marks, Mark::kSaturated, threshold,
          [&](int, int k) { return values[k] == extreme && values[k - 1] == extreme; },
          [](int, int) { return true; });
    }
  }
  if (options.detect_stuck) {
    // A slow signal through a coarse converter holds one level for a while and then
    // steps to the next one. In a channel that repeats values in its short runs (at
    // least 1 sample in 100: it is quantised), a run that the channel enters and leaves
    // by at most four resolution steps (the smallest change between its samples, or the
    // tolerance when larger) is a level, not a frozen sensor. A frozen sensor is left by a jump, or
    // by no sample at all (missing samples, or the end of the segment on both sides). In a channel
    // without repeats the smallest change says nothing about a resolution.
    const RunStatistics stats = improbable(options.stuck_samples);
    const bool quantised = stats.repeat_fraction >= 0.01;
    double resolution = std::numeric_limits<double>::infinity();
    for (int k = 1; k < n; ++k) {
      const double step = std::abs(values[k] - values[k - 1]);
      if (marks[k] == Mark::kClean && marks[k - 1] == Mark::kClean && step > 0.0) {
        resolution = std::min(resolution, step);
      }
    }
    const double level_step = 4.0 * std::max(resolution, options.stuck_tolerance);
    auto frozen = [&](int first, int length) {
      const int last = first + length - 1;
      if (!quantised) return true;
      const bool before = first > 0, after = last < n - 1;
      if (!before && !after) return true;
      if ((before && marks[first - 1] != Mark::kClean) ||
          (after && marks[last + 1] != Mark::kClean))
        return true;
      const bool small_entry = !before || std::abs(values[first] - values[first - 1]) <= level_step;
      const bool small_exit = !after || std::abs(values[last + 1] - values[last]) <= level_step;
      return !(small_entry && small_exit);
    };
    MarkRuns(&marks, Mark::kStuck, stats.improbable_length, repeats, frozen);
  }
  std::vector<SampleStretch> stretches;
  for (int k = 0; k < n;) {
    if (marks[k] == Mark::kClean || marks[k] == Mark::kUnused) {
      ++k;
      continue;
    }
    int end = k + 1;
    while (end < n && marks[end] == marks[k]) ++end;
    stretches.push_back({output, k, end - k, ReasonOf(marks[k])});
    k = end;
  }
  return stretches;
}

std::vector<SampleStretch> ScreenSegment(const Segment& segment,
                                         const ChannelScreeningOptions& options,
                                         const std::vector<SaturationLimits>& limits) {
  const int ny = static_cast<int>(segment.measurements.rows());
  if (!limits.empty() && static_cast<int>(limits.size()) != ny) {
    throw std::invalid_argument("ScreenSegment: " + std::to_string(limits.size()) +
                                " saturation limits for " + std::to_string(ny) + " outputs");
  }
  std::vector<SampleStretch> all;
  for (int o = 0; o < ny; ++o) {
    const Eigen::VectorXd z = segment.measurements.row(o).transpose();
    const Eigen::VectorXd used = segment.output_used.size() == 0
                                     ? Eigen::VectorXd()
                                     : Eigen::VectorXd(segment.output_used.row(o).transpose());
    const std::vector<SampleStretch> found =
        ScreenChannel(z, options, limits.empty() ? SaturationLimits{} : limits[o], o, used);
    all.insert(all.end(), found.begin(), found.end());
  }
  return all;
}

SampleStretch DeletionWindow(const Segment& segment, int output, double from_s, double to_s) {
  const std::string where = "segment '" + segment.name + "': ";
  if (output < 0 || output >= segment.measurements.rows()) {
    throw InputError(where + "output " + std::to_string(output) +
                     " does not exist (the segment has " +
                     std::to_string(segment.measurements.rows()) + " outputs)");
  }
  if (std::isnan(from_s) || std::isnan(to_s) || from_s > to_s) {
    throw InputError(where + "the deletion window from " + FormatOptionNumber(from_s) + " s to " +
                     FormatOptionNumber(to_s) + " s must have from <= to");
  }
  const double slack = 1e-6 * segment.sample_time_s;
  SampleStretch s{output, 0, 0, DeletionReason::kCaseFile};
  const int n = segment.num_samples();
  int k = 0;
  while (k < n && segment.time_s[k] < from_s - slack) ++k;
  s.first_sample = k;
  while (k < n && segment.time_s[k] <= to_s + slack) ++k;
  s.num_samples = k - s.first_sample;
  if (s.num_samples == 0) s.first_sample = 0;
  return s;
}

void ApplyDeletions(const std::vector<SampleStretch>& stretches,
                    const std::vector<std::string>& output_channels, Segment* segment) {
  Segment& s = *segment;
  const int ny = static_cast<int>(s.measurements.rows());
  const int n = static_cast<int>(s.measurements.cols());
  if (static_cast<int>(output_channels.size()) != ny) {
    throw std::invalid_argument("ApplyDeletions: " + std::to_string(output_channels.size()) +
                                " channel names for " + std::to_string(ny) + " outputs");
  }
  if (s.output_used.size() == 0) s.output_used = Eigen::MatrixXd::Ones(ny, n);
  const Eigen::VectorXd used_before = s.output_used.rowwise().sum();

  // The newly deleted samples of each (output, reason), in sample order.
  struct Piece {
    int output;
    DeletionReason reason;
    int first;
    int last;
  };
  std::vector<Piece> pieces;
  for (const SampleStretch& st : stretches) {
    if (st.output < 0 || st.output >= ny || st.num_samples < 0 || st.first_sample < 0 ||
        (st.num_samples > 0 && st.last_sample() >= n)) {
      throw std::invalid_argument("ApplyDeletions: stretch of output " + std::to_string(st.output) +
                                  ", samples " + std::to_string(st.first_sample) + " + " +
                                  std::to_string(st.num_samples) + " is outside the segment");
    }
    for (int k = st.first_sample; k <= st.last_sample(); ++k) {
      if (s.output_used(st.output, k) == 0.0) continue;  // keeps its first reason
      s.output_used(st.output, k) = 0.0;
      s.measurements(st.output, k) = 0.0;
      pieces.push_back({st.output, st.reason, k, k});
    }
  }
  std::sort(pieces.begin(), pieces.end(), [](const Piece& a, const Piece& b) {
    return std::make_tuple(a.output, static_cast<int>(a.reason), a.first) <
           std::make_tuple(b.output, static_cast<int>(b.reason), b.first);
  });
  std::vector<Piece> merged;
  for (const Piece& p : pieces) {
    if (!merged.empty() && merged.back().output == p.output && merged.back().reason == p.reason &&
        merged.back().last + 1 == p.first) {
      merged.back().last = p.last;
    } else {
      merged.push_back(p);
    }
  }

  for (const Piece& p : merged) {
    s.deleted.push_back({output_channels[p.output], p.output, ToString(p.reason), s.time_s[p.first],
                         s.time_s[p.last], p.last - p.first + 1});
  }
  std::stable_sort(s.deleted.begin(), s.deleted.end(),
                   [](const DeletedSamples& a, const DeletedSamples& b) {
                     return std::tie(a.output, a.begin_s) < std::tie(b.output, b.begin_s);
                   });
  // Entries of one output and reason that touch become one (a new stretch that continues
  // an earlier one). Only contiguous entries are joined: their samples fill begin..end.
  auto index_of = [&s, n](double t) {
    const double* begin = s.time_s.data();
    const double* it = std::lower_bound(begin, begin + n, t - 1e-6 * s.sample_time_s);
    return static_cast<int>(it - begin);
  };
  auto contiguous = [&](const DeletedSamples& d) {
    return index_of(d.end_s) - index_of(d.begin_s) + 1 == d.samples;
  };
  std::vector<DeletedSamples> joined;
  for (DeletedSamples& d : s.deleted) {
    if (!joined.empty()) {
      DeletedSamples& last = joined.back();
      if (last.output == d.output && last.reason == d.reason && contiguous(last) && contiguous(d) &&
          index_of(last.end_s) + 1 == index_of(d.begin_s)) {
        last.end_s = d.end_s;
        last.samples += d.samples;
        continue;
      }
    }
    joined.push_back(std::move(d));
  }
  s.deleted = std::move(joined);

  for (int o = 0; o < ny; ++o) {
    if (used_before[o] > 0.0 && s.output_used.row(o).sum() == 0.0) {
      s.warnings.push_back("segment '" + s.name + "': every sample of output channel '" +
                           output_channels[o] +
                           "' is deleted; it carries no information in this segment");
    }
  }
}

}  // namespace mlid
