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

using DocumentedTable = std::map<std::string, std::vector<std::string>>;

// The tables of docs/case-file.md from the heading that starts with `heading` to the next
// heading of its level or above, each by key: type, default, valid, meaning as written
// (backticks kept; a row whose first cell names several keys is left out).
std::vector<DocumentedTable> DocumentedTables(const std::string& heading) {
  std::ifstream in(std::string(MLID_SOURCE_DIR) + "/docs/case-file.md");
  const std::string level = heading.substr(0, heading.find(' ') + 1);  // "## " or "### "
  std::vector<DocumentedTable> tables;
  bool in_section = false, in_table = false;
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(heading, 0) == 0) {
      in_section = true;
      continue;
    }
    if (in_section && line[0] == '#' && line.find(' ') <= level.size() - 1) break;
    if (!in_section) continue;
    if (line.rfind("|", 0) != 0) {
      in_table = false;
      continue;
    }
    if (line.find(" key |") != std::string::npos && !in_table) {
      tables.emplace_back();
      in_table = true;
      continue;
    }
    if (line.rfind("| ---", 0) == 0) continue;
    std::vector<std::string> cells;
    std::istringstream row(line.substr(1));
    std::string cell;
    while (cells.size() < 5 && std::getline(row, cell, '|')) {
      cell.erase(0, cell.find_first_not_of(' '));
      cell.erase(cell.find_last_not_of(' ') + 1);
      cells.push_back(cell);
    }
    const std::string& keys = cells[0];
    if (cells.size() == 5 && keys.size() > 2 && keys.find(',') == std::string::npos) {
      tables.back()[keys.substr(1, keys.size() - 2)] = {cells.begin() + 1, cells.end()};
    }
  }
  return tables;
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

// Each declared row agrees with its documented row: type, default and range. With
// `all`, every declared row must be documented; else rows the table leaves out or gives
// no type ("as output error") are skipped. Returns the number of rows compared.
int ExpectDocumented(const std::vector<CaseOptionRow>& rows, const DocumentedTable& doc, bool all) {
  int compared = 0;
  for (const CaseOptionRow& row : rows) {
    if (!row.declared) continue;
    const auto it = doc.find(row.key);
    if (it == doc.end() || (!all && it->second[0].empty())) {
      if (all) ADD_FAILURE() << row.key << " is not documented";
      continue;
    }
    ++compared;
    const std::vector<std::string>& cells = it->second;
    EXPECT_EQ(cells[0].rfind(row.type, 0), 0u)
        << row.key << ": " << cells[0];  // "number (`inf` allowed)"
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
  return compared;
}

// Each option OutputErrorOptions::VisitFields (and EquationErrorOptions::VisitFields)
// declares is documented with its declared type, default and range: docs/case-file.md
// cannot drift from the structs.
TEST(CaseOptionTable, TheDocumentedTypeDefaultAndRangeOfEachDeclaredKeyAreTheDeclaredOnes) {
  const std::vector<DocumentedTable> doc = DocumentedTables("## `[options]`");
  ASSERT_EQ(doc.size(), 2u);  // output error, [options.equation_error]
  // noise, the integrator's 3, the optimizer's 10, sensitivities and their step, the
  // start search's 3, coloured_residual_correction, correlation_warning, fit_max_lag,
  // wild_point_gate.
  EXPECT_EQ(ExpectDocumented(CaseOptionTable(), doc[0], true), 23);
  EXPECT_EQ(ExpectDocumented(EquationErrorOptionTable(), doc[1], true), 4);
}

// The same for the filters' own defaults and ranges (FilterErrorOptions and
// ExtendedFilterErrorOptions::VisitFields), where their tables give them.
TEST(CaseOptionTable, TheFilterTablesDocumentTheDeclaredTypesDefaultsAndRanges) {
  const std::vector<DocumentedTable> steady = DocumentedTables("### Filter-error options");
  ASSERT_EQ(steady.size(), 2u);  // the filter and its point; the steady-state filter
  DocumentedTable both = steady[0];
  both.insert(steady[1].begin(), steady[1].end());
  // filter, the steady-state filter's 16 (not the integrator's: "as output error").
  EXPECT_EQ(ExpectDocumented(FilterOptionRows(/*extended=*/false), both, false), 17);
  const std::vector<DocumentedTable> extended = DocumentedTables("### The extended filter");
  ASSERT_EQ(extended.size(), 1u);
  // Its 8 and the optimizer's 7 it lists on their own (max_iterations = 100).
  EXPECT_EQ(ExpectDocumented(FilterOptionRows(/*extended=*/true), extended[0], false), 15);
}

TEST(CaseOptionTable, EveryRowHasAContextADocAndAReader) {
  KeySet seen;
  for (const CaseOptionRow& row : CaseOptionTable()) {
    EXPECT_TRUE(seen.insert(row.key).second) << row.key << " is listed twice";
    EXPECT_NE(row.contexts & kAnyContext, 0) << row.key;
    EXPECT_GT(std::string(row.doc).size(), 10u) << row.key;
    EXPECT_TRUE(row.read != nullptr || row.declared || row.filter_declared) << row.key;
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
