// SPDX-License-Identifier: Apache-2.0
#include "mlid/channel_screening.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <tuple>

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

// Marks every maximal run of clean samples k for which `same(k)` holds (the sample
// continues the run begun at `start`) and whose length is at least `min_length`.
template <class Continues>
void MarkRuns(std::vector<Mark>* marks, int min_length, Mark mark, Continues&& continues) {
  const int n = static_cast<int>(marks->size());
  int k = 0;
  while (k < n) {
    if ((*marks)[k] != Mark::kClean) {
      ++k;
      continue;
    }
    int end = k + 1;
    while (end < n && (*marks)[end] == Mark::kClean && continues(k, end)) ++end;
    if (end - k >= min_length) std::fill(marks->begin() + k, marks->begin() + end, mark);
    k = end;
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
  if (options.detect_saturated && clean >= 2 && lowest < highest) {
    // Runs at the channel's own extremes: exact equality, as a clipping converter gives.
    for (const double extreme : {highest, lowest}) {
      MarkRuns(&marks, options.saturated_samples, Mark::kSaturated,
               [&](int, int k) { return values[k] == extreme && values[k - 1] == extreme; });
    }
  }
  if (options.detect_stuck) {
    // A run whose every sample is within the tolerance of its first (not of its
    // neighbour, so that a slow drift is not taken for a frozen value).
    MarkRuns(&marks, options.stuck_samples, Mark::kStuck, [&](int start, int k) {
      return std::abs(values[k] - values[start]) <= options.stuck_tolerance;
    });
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
