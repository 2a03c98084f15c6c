// SPDX-License-Identifier: Apache-2.0
// The [options] table of the case-file reader (src/case_options.cc) against the option
// tables of docs/case-file.md: a key added to one and not the other fails here.
#include <gtest/gtest.h>

#include <fstream>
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

TEST(CaseOptionTable, EveryRowHasAContextADocAndAReader) {
  KeySet seen;
  for (const CaseOptionRow& row : CaseOptionTable()) {
    EXPECT_TRUE(seen.insert(row.key).second) << row.key << " is listed twice";
    EXPECT_NE(row.contexts & kAnyContext, 0) << row.key;
    EXPECT_GT(std::string(row.doc).size(), 10u) << row.key;
    EXPECT_NE(row.read, nullptr) << row.key;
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
