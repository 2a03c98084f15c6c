// SPDX-License-Identifier: Apache-2.0
// The layering of the library: no header or source file includes a public header of a
// higher room. The rooms and their order are read from the ```layers block of
// docs/architecture.md, so the page and the check cannot drift apart.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

namespace mlid {
namespace {

namespace fs = std::filesystem;

struct Room {
  std::string name;
  std::vector<std::string> patterns;
};

// '*' matches any run of characters but '/'; everything else matches itself.
bool GlobMatch(const std::string& pattern, const std::string& text) {
  size_t p = 0, t = 0, star = std::string::npos, resume = 0;
  while (t < text.size()) {
    if (p < pattern.size() && pattern[p] == '*') {
      star = p++;
      resume = t;
    } else if (p < pattern.size() && pattern[p] == text[t]) {
      ++p;
      ++t;
    } else if (star != std::string::npos && text[resume] != '/') {
      p = star + 1;
      t = ++resume;
    } else {
      return false;
    }
  }
  while (p < pattern.size() && pattern[p] == '*') ++p;
  return p == pattern.size();
}

std::string Trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r") - a + 1);
}

// The rooms of the ```layers block, lowest first. A line "name: pattern ..." opens a
// room, an indented line continues it, '#' starts a comment.
std::vector<Room> ReadRooms(const fs::path& doc, std::vector<std::string>* problems) {
  std::ifstream in(doc);
  if (!in) {
    problems->push_back(doc.string() + ": cannot be read");
    return {};
  }
  std::vector<Room> rooms;
  std::string line;
  bool inside = false, closed = false;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (!inside) {
      inside = Trim(line) == "```layers";
      continue;
    }
    if (Trim(line) == "```") {
      closed = true;
      break;
    }
    const std::string text = Trim(line.substr(0, line.find('#')));
    if (text.empty()) continue;
    const std::string where = doc.string() + ":" + std::to_string(number) + ": ";
    std::string patterns = text;
    if (line[0] != ' ' && line[0] != '\t') {
      const size_t colon = text.find(':');
      if (colon == std::string::npos || Trim(text.substr(0, colon)).empty()) {
        problems->push_back(where + "expected 'room: patterns', found '" + text + "'");
        continue;
      }
      rooms.push_back({Trim(text.substr(0, colon)), {}});
      patterns = text.substr(colon + 1);
    } else if (rooms.empty()) {
      problems->push_back(where + "an indented line before the first room");
      continue;
    }
    std::istringstream words(patterns);
    for (std::string w; words >> w;) rooms.back().patterns.push_back(w);
  }
  if (!inside) problems->push_back(doc.string() + ": no ```layers block");
  if (inside && !closed) problems->push_back(doc.string() + ": the ```layers block is not closed");
  if (inside && closed && rooms.empty()) {
    problems->push_back(doc.string() + ": the ```layers block names no room");
  }
  return rooms;
}

class Layering {
 public:
  explicit Layering(const fs::path& root) : root_(root) {
    rooms_ = ReadRooms(root / "docs" / "architecture.md", &problems_);
    if (rooms_.empty()) return;
    CollectFiles();
    // Every pattern places at least one file: a stale entry is a page out of date.
    for (const Room& r : rooms_) {
      for (const std::string& p : r.patterns) {
        bool used = false;
        for (const auto& [key, path] : files_) used = used || GlobMatch(p, key);
        if (!used) {
          problems_.push_back("docs/architecture.md: room '" + r.name + "' lists '" + p +
                              "', which matches no file");
        }
      }
    }
    for (const auto& [key, path] : files_) CheckFile(key, path);
  }

  const std::vector<std::string>& problems() const { return problems_; }

 private:
  // Headers are keyed by their path under include/mlid/ ("aircraft/trim.h"; version.h.in
  // as version.h), source files by "src/<path>".
  void CollectFiles() {
    const fs::path public_root = root_ / "include" / "mlid";
    for (const auto& e : fs::recursive_directory_iterator(public_root)) {
      if (!e.is_regular_file()) continue;
      std::string key = fs::relative(e.path(), public_root).generic_string();
      if (key.size() > 3 && key.compare(key.size() - 3, 3, ".in") == 0) key.resize(key.size() - 3);
      if (key.size() > 2 && key.compare(key.size() - 2, 2, ".h") == 0) {
        files_[key] = e.path();
      }
    }
    for (const auto& e : fs::recursive_directory_iterator(root_ / "src")) {
      const std::string ext = e.path().extension().string();
      if (!e.is_regular_file() || (ext != ".cc" && ext != ".h")) continue;
      files_["src/" + fs::relative(e.path(), root_ / "src").generic_string()] = e.path();
    }
  }

  // The room of a file: a source file takes the room of the public header of its name
  // (src/aircraft/trim.cc: aircraft/trim.h); everything else the block's patterns, a
  // name written out winning over a '*' pattern. Empty with a problem when there is
  // none or more than one.
  std::optional<int> RoomOf(const std::string& key) {
    const auto known = room_of_.find(key);
    if (known != room_of_.end()) return known->second;
    std::optional<int> room;
    if (key.compare(0, 4, "src/") == 0) {
      const std::string stem = fs::path(key.substr(4)).replace_extension(".h").generic_string();
      if (files_.count(stem)) room = RoomOf(stem);
    }
    for (int exact = 1; !room && exact >= 0; --exact) {
      std::vector<int> found;
      for (int r = 0; r < static_cast<int>(rooms_.size()); ++r) {
        for (const std::string& p : rooms_[r].patterns) {
          const bool is_exact = p.find('*') == std::string::npos;
          if (is_exact == (exact == 1) && GlobMatch(p, key) &&
              std::find(found.begin(), found.end(), r) == found.end()) {
            found.push_back(r);
          }
        }
      }
      if (found.size() > 1) {
        problems_.push_back(key + ": placed in more than one room ('" + rooms_[found[0]].name +
                            "', '" + rooms_[found[1]].name + "') by docs/architecture.md");
        room_of_[key] = std::nullopt;
        return std::nullopt;
      }
      if (found.size() == 1) room = found[0];
    }
    if (!room) problems_.push_back(key + ": in no room of docs/architecture.md's ```layers block");
    room_of_[key] = room;
    return room;
  }

  // The key of an included file of the tree, or empty for a file outside it (a system or
  // third-party header).
  std::string Resolve(const fs::path& including, const std::string& target, bool quoted) {
    std::vector<fs::path> candidates;
    if (quoted) candidates.push_back(including.parent_path() / target);
    candidates.push_back(root_ / "include" / target);
    candidates.push_back(root_ / "src" / target);
    for (const fs::path& c : candidates) {
      const fs::path n = c.lexically_normal();
      const std::string public_rel =
          n.lexically_relative(root_ / "include" / "mlid").generic_string();
      if (!public_rel.empty() && public_rel.compare(0, 2, "..") != 0 && files_.count(public_rel)) {
        return public_rel;
      }
      const std::string src_rel = n.lexically_relative(root_ / "src").generic_string();
      if (!src_rel.empty() && src_rel.compare(0, 2, "..") != 0 && files_.count("src/" + src_rel)) {
        return "src/" + src_rel;
      }
    }
    return "";
  }

  void CheckFile(const std::string& key, const fs::path& path) {
    const std::optional<int> room = RoomOf(key);
    std::ifstream in(path);
    const std::string shown = fs::relative(path, root_).generic_string();
    static const std::regex include_line(R"(^\s*#\s*include\b(.*)$)");
    static const std::regex target_form(R"(^\s*(["<])([^">]+)[">].*$)");
    std::string line;
    for (int number = 1; std::getline(in, line); ++number) {
      std::smatch m, t;
      if (!std::regex_match(line, m, include_line)) continue;
      const std::string where = shown + ":" + std::to_string(number) + ": ";
      const std::string rest = m[1].str();
      if (!std::regex_match(rest, t, target_form)) {
        problems_.push_back(where + "an include the check cannot read: '" + Trim(line) + "'");
        continue;
      }
      const std::string target = Resolve(path, t[2].str(), t[1].str() == "\"");
      if (target.empty() || !room) continue;
      const std::optional<int> target_room = RoomOf(target);
      if (target_room && *target_room > *room) {
        problems_.push_back(where + "room '" + rooms_[*room].name + "' includes " + t[2].str() +
                            " of the higher room '" + rooms_[*target_room].name + "'");
      }
    }
  }

  fs::path root_;
  std::vector<Room> rooms_;
  std::map<std::string, fs::path> files_;
  std::map<std::string, std::optional<int>> room_of_;
  std::vector<std::string> problems_;
};

std::string Joined(const std::vector<std::string>& lines) {
  std::string out;
  for (const std::string& l : lines) out += l + "\n";
  return out;
}

fs::path SourceRoot() {
  const char* root = std::getenv("MLID_LAYERING_ROOT");
  return root && *root ? fs::path(root) : fs::path(MLID_SOURCE_DIR);
}

TEST(Layering, NoFileIncludesAHeaderOfAHigherRoom) {
  const Layering check(SourceRoot());
  EXPECT_TRUE(check.problems().empty()) << Joined(check.problems());
}

// A tree of three rooms in a scratch directory.
class ScratchTree {
 public:
  ScratchTree() {
    const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::path(::testing::TempDir()) / "mlid_layering_test" / info->name();
    fs::remove_all(root_);
    fs::create_directories(root_ / "docs");
    fs::create_directories(root_ / "include" / "mlid" / "deep");
    fs::create_directories(root_ / "src");
    Write("docs/architecture.md",
          "# Architecture\n\n```layers\n# lowest first\nlow: low.h\nmiddle: middle.h\n"
          "  src/helper.cc\nhigh: high.h deep/*\n```\n");
    Write("include/mlid/low.h", "#pragma once\n#include <vector>\n");
    Write("include/mlid/middle.h", "#pragma once\n#include \"mlid/low.h\"\n");
    Write("include/mlid/high.h", "#pragma once\n#include \"mlid/middle.h\"\n");
    Write("include/mlid/deep/top.h", "#pragma once\n#include \"../high.h\"\n");
    Write("src/middle.cc", "#include \"mlid/middle.h\"\n#include \"mlid/low.h\"\n");
    Write("src/helper.cc", "#include \"mlid/middle.h\"\n");
  }
  void Write(const std::string& rel, const std::string& text) const {
    std::ofstream(root_ / rel) << text;
  }
  const fs::path& root() const { return root_; }

 private:
  fs::path root_;
};

TEST(Layering, AScratchTreeInOrderPasses) {
  const ScratchTree tree;
  EXPECT_TRUE(Layering(tree.root()).problems().empty()) << Joined(Layering(tree.root()).problems());
}

TEST(Layering, AnInvertedIncludeFailsNamingFileLineAndBothRooms) {
  const ScratchTree tree;
  tree.Write("include/mlid/low.h", "#pragma once\n#include <vector>\n  #  include <mlid/high.h>\n");
  EXPECT_EQ(Layering(tree.root()).problems(),
            std::vector<std::string>{
                "include/mlid/low.h:3: room 'low' includes mlid/high.h of the higher room 'high'"});
  // From a source file, by a relative path, and to a header placed by a '*' pattern.
  tree.Write("include/mlid/low.h", "#pragma once\n");
  tree.Write("src/middle.cc",
             "#include \"mlid/middle.h\"\n#include \"../include/mlid/deep/top.h\"\n");
  EXPECT_EQ(Layering(tree.root()).problems(),
            std::vector<std::string>{"src/middle.cc:2: room 'middle' includes "
                                     "../include/mlid/deep/top.h of the higher room 'high'"});
}

TEST(Layering, AFileInNoRoomAStaleEntryAndAnUnreadableIncludeFail) {
  const ScratchTree tree;
  tree.Write("include/mlid/new.h", "#pragma once\n");
  tree.Write("docs/architecture.md",
             "```layers\nlow: low.h gone.h\nmiddle: middle.h src/helper.cc\n"
             "high: high.h deep/* new.h\n```\n");
  EXPECT_TRUE(Layering(tree.root()).problems() ==
              std::vector<std::string>{
                  "docs/architecture.md: room 'low' lists 'gone.h', which matches no file"})
      << Joined(Layering(tree.root()).problems());
  tree.Write("docs/architecture.md",
             "```layers\nlow: low.h\nmiddle: middle.h src/helper.cc\n"
             "high: high.h deep/*\n```\n");
  EXPECT_EQ(
      Layering(tree.root()).problems(),
      std::vector<std::string>{"new.h: in no room of docs/architecture.md's ```layers block"});
  tree.Write("include/mlid/new.h", "#pragma once\n#include MLID_SOMETHING\n");
  tree.Write(
      "docs/architecture.md",
      "```layers\nlow: low.h\nmiddle: middle.h src/helper.cc\nhigh: high.h deep/* new.h\n```\n");
  EXPECT_EQ(
      Layering(tree.root()).problems(),
      std::vector<std::string>{
          "include/mlid/new.h:2: an include the check cannot read: '#include MLID_SOMETHING'"});
}

TEST(Layering, APageWithoutTheBlockFails) {
  const ScratchTree tree;
  tree.Write("docs/architecture.md", "# Architecture\n\nno block\n");
  EXPECT_EQ(Layering(tree.root()).problems(),
            std::vector<std::string>{(tree.root() / "docs" / "architecture.md").string() +
                                     ": no ```layers block"});
}

}  // namespace
}  // namespace mlid
