// SPDX-License-Identifier: Apache-2.0
// The [options] table of the case-file reader (src/case_options.cc) against the option
// tables of docs/case-file.md: a key added to one and not the other fails here.
#include <gtest/gtest.h>

#include <cctype>
#include <cstdlib>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "case_reader.h"

namespace mlid::internal {
namespace {

using KeySet = std::set<std::string>;

// The key names of each "| key | ..." table of the [options] and filter-error options
// sections of docs/case-file.md, in the order of the document (the first cell may name several
// keys, each in backticks).
std::vector<KeySet> DocumentedOptionTables() {
  std::ifstream in(std::string(MLID_SOURCE_DIR) + "/docs/case-file.md");
  EXPECT_TRUE(in.good()) << "cannot read docs/case-file.md";
  std::vector<KeySet> tables;
  bool in_options = false, in_table = false;
  std::string line;
  while (std::getline(in, line)) {
    // From "## `[options]`" to the next section, and from "### Filter-error options" to
    // the example after the filters' options.
    if (line.rfind("## ", 0) == 0 || line.rfind("### An example that reproduces", 0) == 0) {
      in_options = line.rfind("## `[options]`", 0) == 0;
    }
    if (line.rfind("### Filter-error options", 0) == 0) in_options = true;
    if (!in_options) continue;
    if (line.rfind("| key |", 0) == 0) {
      tables.emplace_back();
      in_table = true;
      continue;
    }
    if (!in_table || line.rfind("| ---", 0) == 0) continue;
    if (line.rfind("|", 0) != 0) {
      in_table = false;
      continue;
    }
    const std::string first = line.substr(1, line.find('|', 1) - 1);
    std::istringstream cell(first);
    std::string piece;
    for (int i = 0; std::getline(cell, piece, '`'); ++i) {
      if (i % 2 == 1) tables.back().insert(piece);
    }
  }
  return tables;
}

// The cells of the first table of "## `[options]`" whose header starts with `header`
// ("| key |": output error's keys), by key: type, default, valid, meaning, as written
// (backticks kept).
std::map<std::string, std::vector<std::string>> DocumentedRows(const std::string& header) {
  std::ifstream in(std::string(MLID_SOURCE_DIR) + "/docs/case-file.md");
  std::map<std::string, std::vector<std::string>> rows;
  bool in_section = false, in_table = false;
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("## ", 0) == 0) in_section = line.rfind("## `[options]`", 0) == 0;
    if (!in_section) continue;
    if (line.rfind(header, 0) == 0) in_table = true;
    if (!in_table || line.rfind(header, 0) == 0 || line.rfind("| ---", 0) == 0) continue;
    if (line.rfind("|", 0) != 0) break;  // the end of the first table
    std::vector<std::string> cells;
    std::istringstream row(line.substr(1));
    std::string cell;
    while (cells.size() < 5 && std::getline(row, cell, '|')) {
      cell.erase(0, cell.find_first_not_of(' '));
      cell.erase(cell.find_last_not_of(' ') + 1);
      cells.push_back(cell);
    }
    if (cells.size() == 5 && cells[0].size() > 2) {
      rows[cells[0].substr(1, cells[0].size() - 2)] = {cells.begin() + 1, cells.end()};
    }
  }
  return rows;
}

std::string StripBackticks(std::string s) {
  std::string out;
  for (char c : s) {
    if (c != '`') out += c;
  }
  return out;
}

// A range cell read as text with its numbers as doubles: "[10, 1e6]" and "[10, 1000000]"
// agree, and so do "≥ 0" and ">= 0".
std::string NormalisedRange(std::string s) {
  const std::string ge = "\xe2\x89\xa5";  // ≥
  if (s.rfind(ge, 0) == 0) s = ">=" + s.substr(ge.size());
  std::string out;
  for (size_t i = 0; i < s.size();) {
    char* end = nullptr;
    const double x = std::strtod(s.c_str() + i, &end);
    if (end != s.c_str() + i && (std::isdigit(s[i]) || s[i] == '-')) {
      out += std::to_string(x);
      i = static_cast<size_t>(end - s.c_str());
    } else {
      if (s[i] != ' ') out += s[i];
      ++i;
    }
  }
  return out;
}

KeySet RowsFor(int context) {
  KeySet out;
  for (const CaseOptionRow& row : CaseOptionTable()) {
    if (row.contexts & context) out.insert(row.key);
  }
  return out;
}

KeySet Union(std::initializer_list<KeySet> sets) {
  KeySet out;
  for (const KeySet& s : sets) out.insert(s.begin(), s.end());
  return out;
}

TEST(CaseOptionTable, TheDocumentedOptionTablesListExactlyTheReadersKeys) {
  const std::vector<KeySet> doc = DocumentedOptionTables();
  // Output error; the filter and its linearisation point; the steady-state filter; the
  // extended filter.
  ASSERT_EQ(doc.size(), 4u);
  const KeySet sub_table = {"equation_error"};  // its own table, [options.equation_error]
  const KeySet both_methods = {"start", "equation_error"};
  EXPECT_EQ(Union({doc[0], sub_table}), RowsFor(kOutputErrorContext));
  EXPECT_EQ(Union({doc[1], doc[2], both_methods}), RowsFor(kSteadyStateContext));
  EXPECT_EQ(Union({doc[1], doc[3], both_methods}),
            Union({RowsFor(kExtendedContext), {"linearization_point"}}));
  EXPECT_EQ(Union({doc[0], doc[1], doc[2], doc[3], sub_table}), RowsFor(kAnyContext));
}

// Each declared row agrees with its documented row: type, default and range.
int ExpectDocumented(const std::vector<CaseOptionRow>& rows, const std::string& header) {
  const auto doc = DocumentedRows(header);
  int declared = 0;
  for (const CaseOptionRow& row : rows) {
    if (!row.declared) continue;
    ++declared;
    const auto it = doc.find(row.key);
    if (it == doc.end()) {
      ADD_FAILURE() << row.key << " is not in the table " << header;
      continue;
    }
    const std::vector<std::string>& cells = it->second;
    EXPECT_EQ(cells[0], row.type) << row.key;
    const std::string written = StripBackticks(cells[1]);
    if (row.type == "number" || row.type == "integer") {
      EXPECT_EQ(std::strtod(written.c_str(), nullptr),
                std::strtod(row.default_value.c_str(), nullptr))
          << row.key << ": documented " << written << ", declared " << row.default_value;
      EXPECT_EQ(NormalisedRange(cells[2]), NormalisedRange(row.valid))
          << row.key << ": documented " << cells[2] << ", declared " << row.valid;
    } else {
      EXPECT_EQ(written, row.default_value) << row.key;
      EXPECT_EQ(StripBackticks(cells[2]), row.valid) << row.key;
    }
  }
  return declared;
}

// Each option OutputErrorOptions::VisitFields (and EquationErrorOptions::VisitFields)
// declares is documented with its declared type, default and range: docs/case-file.md
// cannot drift from the structs.
TEST(CaseOptionTable, TheDocumentedTypeDefaultAndRangeOfEachDeclaredKeyAreTheDeclaredOnes) {
  // noise, the integrator's 3, the optimizer's 9, sensitivities and their step, the
  // start search's 3, coloured_residual_correction, correlation_warning, fit_max_lag.
  EXPECT_EQ(ExpectDocumented(CaseOptionTable(), "| key |"), 21);
  EXPECT_EQ(ExpectDocumented(EquationErrorOptionTable(), "| `[options.equation_error]` key |"), 4);
}

TEST(CaseOptionTable, EveryRowHasAContextADocAndAReader) {
  KeySet seen;
  for (const CaseOptionRow& row : CaseOptionTable()) {
    EXPECT_TRUE(seen.insert(row.key).second) << row.key << " is listed twice";
    EXPECT_NE(row.contexts & kAnyContext, 0) << row.key;
    EXPECT_GT(std::string(row.doc).size(), 10u) << row.key;
    EXPECT_TRUE(row.read != nullptr || row.declared) << row.key;
  }
  EXPECT_EQ(CaseOptionTable().front().key, std::string("filter"))
      << "the filter is applied first: the other keys are read for it";
}

TEST(CaseOptionTable, ContextsAreDescribedByMethodAndFilter) {
  EXPECT_EQ(DescribeContexts(kOutputErrorContext), "method = \"output-error\"");
  EXPECT_EQ(DescribeContexts(kEstimatedRContext),
            "method = \"filter-error\" with filter = \"extended\" or method = \"filter-error\" "
            "with filter = \"discrete-steady-state\"");
}

}  // namespace
}  // namespace mlid::internal
