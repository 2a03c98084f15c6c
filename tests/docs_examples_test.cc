// SPDX-License-Identifier: Apache-2.0
//
// The docs' printed examples come from the tool: every fenced block a `doc-test`
// comment marks is replayed here, so that a changed message or a changed result makes
// this test fail instead of leaving the docs wrong. The markers (HTML comments, not
// rendered) come before a fenced block:
//
//   <!-- doc-test: file PATH -->    the block is a file the reader writes (PATH in the
//                                   workspace)
//   <!-- doc-test: run [in DIR] --> the block's lines are shell commands, run in
//                                   the workspace (or its folder DIR); their output
//                                   (stdout and stderr) is kept
//   <!-- doc-test: run-with-shared-data -->  as run, for commands that read
//                                   ../shared/data/real: skipped, with the output that
//                                   follows, when it is missing (a failure when
//                                   MLID_REQUIRE_REFERENCE_DATA is set)
//   <!-- doc-test: output -->       the block is that output: its lines must appear in
//                                   order, each right after the one before, except that
//                                   a line "..." (indented or not) skips any number of
//                                   lines
//
// Each document runs in a fresh workspace laid out as the repository: examples/ and
// tests/data/ are links to the source tree, build/mlid is the tool under test, so the
// docs' "./build/mlid" and "../build/mlid" work as written. Timings ("2.45 ms") and the
// workspace path are the only text normalised.
#include <gtest/gtest.h>

#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;

const std::string kSource = MLID_SOURCE_DIR;

struct Block {
  std::string kind;      // "file", "run", "output"
  std::string argument;  // the path, or the folder of a run
  int line = 0;          // 1-based line of the marker
  std::vector<std::string> lines;
};

std::vector<Block> ReadBlocks(const std::string& path) {
  std::ifstream in(path);
  std::vector<Block> blocks;
  std::string line;
  const std::regex marker(
      R"(^<!-- doc-test: (file|run-with-shared-data|run|output)(?: (in )?([^ ]+))? -->\s*$)");
  Block* open = nullptr;
  bool inside = false;
  for (int n = 1; std::getline(in, line); ++n) {
    std::smatch m;
    if (!inside && std::regex_match(line, m, marker)) {
      blocks.push_back({m[1], m[3], n, {}});
      open = &blocks.back();
    } else if (open != nullptr && line.rfind("```", 0) == 0) {
      if (inside) open = nullptr;
      inside = !inside;
    } else if (open != nullptr && inside) {
      open->lines.push_back(line);
    }
  }
  return blocks;
}

std::string Normalised(std::string text, const std::string& workspace) {
  for (size_t at; (at = text.find(workspace)) != std::string::npos;)
    text.replace(at, workspace.size(), "");
  text = std::regex_replace(text, std::regex(R"([0-9.]+(e[-+]?[0-9]+)? ms\b)"), "<t> ms");
  text = std::regex_replace(text, std::regex(R"([ \t]+\n)"), "\n");
  return text;
}

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

// Whether `expected` (with "..." for any run of lines) appears in `actual` in order.
bool Matches(const std::vector<std::string>& expected, const std::vector<std::string>& actual,
             size_t e = 0, size_t a = 0, bool anchored = false) {
  if (e == expected.size()) return true;
  if (expected[e].find_first_not_of(' ') != std::string::npos &&
      expected[e].substr(expected[e].find_first_not_of(' ')) == "...") {
    return Matches(expected, actual, e + 1, a, false);
  }
  for (size_t k = a; k < actual.size(); ++k) {
    if (actual[k] == expected[e] && Matches(expected, actual, e + 1, k + 1, true)) return true;
    if (anchored) return false;
  }
  return false;
}

std::string RunShell(const std::string& command, const std::string& dir) {
  const std::string line = "cd '" + dir + "' && ( " + command + " ) 2>&1";
  FILE* pipe = popen(line.c_str(), "r");
  std::string out;
  char buffer[4096];
  while (pipe && fgets(buffer, sizeof(buffer), pipe)) out += buffer;
  if (pipe) pclose(pipe);
  return out;
}

class DocExamples : public ::testing::TestWithParam<std::string> {};

TEST_P(DocExamples, PrintedOutputIsWhatTheToolPrints) {
  const std::string doc = kSource + "/" + GetParam();
  const std::vector<Block> blocks = ReadBlocks(doc);
  ASSERT_FALSE(blocks.empty()) << doc << " has no doc-test blocks";
  const fs::path workspace =
      fs::path(::testing::TempDir()) / ("doc_" + fs::path(GetParam()).stem().string());
  fs::remove_all(workspace);
  fs::create_directories(workspace / "build");
  fs::create_directories(workspace / "tests");
  fs::create_symlink(kSource + "/examples", workspace / "examples");
  fs::create_symlink(kSource + "/tests/data", workspace / "tests" / "data");
  fs::create_symlink(MLID_CLI_PATH, workspace / "build" / "mlid");
  const std::string path = (workspace / "build").string() + ":" + std::getenv("PATH");
  setenv("PATH", path.c_str(), 1);
  setenv("MLID_SHARED_DATA", MLID_SHARED_DATA_DIR, 1);
  const bool have_data = fs::exists(MLID_SHARED_DATA_DIR);
  std::string output;
  bool skip_output = false;
  int runs = 0, outputs = 0;
  for (const Block& b : blocks) {
    const std::string where = GetParam() + ":" + std::to_string(b.line);
    if (b.kind == "run-with-shared-data" && !have_data) {
      EXPECT_FALSE(MLID_REQUIRE_REFERENCE_DATA)
          << where << ": reference data missing: " << MLID_SHARED_DATA_DIR;
      skip_output = true;
      continue;
    }
    if (b.kind == "output" && skip_output) {
      skip_output = false;
      continue;
    }
    skip_output = false;
    if (b.kind == "file") {
      const fs::path target = workspace / b.argument;
      fs::create_directories(target.parent_path());
      std::ofstream out(target);
      for (const std::string& l : b.lines) out << l << "\n";
    } else if (b.kind == "run" || b.kind == "run-with-shared-data") {
      std::string commands;
      for (const std::string& l : b.lines) {
        if (l.rfind("cd ", 0) != 0) commands += l + "\n";  // the folder is the marker's
      }
      output = Normalised(RunShell(commands, (workspace / b.argument).string()),
                          workspace.string() + "/");
      ++runs;
    } else {
      ++outputs;
      std::string expected;
      for (const std::string& l : b.lines) expected += l + "\n";
      EXPECT_TRUE(Matches(Lines(Normalised(expected, "\x01")), Lines(output)))
          << where << ": the printed output is not what the tool prints.\nprinted:\n"
          << expected << "\nthe tool:\n"
          << output;
    }
  }
  EXPECT_GT(runs, 0) << doc;
  EXPECT_GT(outputs, 0) << doc;
}

INSTANTIATE_TEST_SUITE_P(Docs, DocExamples,
                         ::testing::Values("docs/getting-started.md", "docs/cli.md",
                                           "docs/case-file.md", "docs/report.md"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           std::string name = fs::path(info.param).stem().string();
                           for (char& c : name) {
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           }
                           return name;
                         });

}  // namespace
