// SPDX-License-Identifier: Apache-2.0
// The provenance a case's result records (case_file.h CaseProvenance).
#include <set>
#include <string>

#include "mlid/case_file.h"
#include "mlid/io/hash.h"
#include "mlid/result_json.h"

namespace mlid {

Provenance CaseProvenance(const CaseDefinition& c, const std::string& command) {
  Provenance p;
  p.command = command;
  p.case_file = c.path;
  p.model_file = c.model_path;
  // Two segments cut from one record file (or a model file used as its own record) are
  // one input: hashed and listed once.
  std::set<std::string> listed;
  auto add = [&](const std::string& path) {
    if (listed.insert(path).second) p.input_files.emplace_back(path, Sha256OfFile(path));
  };
  add(c.path);
  add(c.model_path);
  for (const CaseRecord& r : c.records) add(r.path);
  p.timestamp_utc = UtcTimestamp();
  p.jacobian_method = ToString(c.estimation_model->jacobian_method());
  // The mapping validated when the case was loaded, not a second reading of the file.
  p.derivative_set = c.derivative_set;
  p.derivative_set_path = c.derivative_set_path;
  return p;
}

}  // namespace mlid
