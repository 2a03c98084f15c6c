// SPDX-License-Identifier: Apache-2.0
// The internal TOML reader behind every TOML input (src/io/toml_reader.h).
#include "io/toml_reader.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "mlid/error.h"
#include "mlid/simulation_case.h"

namespace mlid::internal {
namespace {

// The message of the InputError that `f` throws ("" and a test failure when none).
template <typename F>
std::string ErrorOf(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError";
  return "";
}

void ExpectStartsWith(const std::string& message, const std::string& start) {
  EXPECT_EQ(message.rfind(start, 0), 0u)
      << "expected '" << start << "' at the start of: " << message;
}

void ExpectContains(const std::string& message, const std::string& part) {
  EXPECT_NE(message.find(part), std::string::npos) << "expected '" << part << "' in: " << message;
}

TEST(TomlReader, InvalidUtf8IsRefusedWithItsLineAndByteOffsetBeforeParsing) {
  // Three bytes '\xff' made toml11 3.7.1 read out of bounds; a Latin-1 'Höhe' too.
  const std::string lone = "'\xff'";
  const std::string m1 = ErrorOf([&] { ParseToml("x = " + lone + "\n", "a.toml"); });
  ExpectStartsWith(m1, "a.toml:1:6: invalid TOML: byte 0xFF at offset 5 (line 1, byte 6");
  ExpectContains(m1, "not UTF-8");

  const std::string latin1 = "[model]\nname = 'H\xf6he'\n";
  const std::string m2 = ErrorOf([&] { ParseToml(latin1, "m.toml"); });
  ExpectStartsWith(m2, "m.toml:2:10: invalid TOML: byte 0xF6 at offset 17 (line 2, byte 10");

  // In a comment, a key and a basic string alike; a truncated sequence at the end.
  ExpectStartsWith(ErrorOf([] { CheckUtf8("a = 1 # \xc3\n", "c.toml"); }), "c.toml:1:9:");
  ExpectStartsWith(ErrorOf([] { CheckUtf8("\n\nk\xe2\x82 = 1", "k.toml"); }), "k.toml:3:2:");
  // Overlong '/', a UTF-16 surrogate and a code point above U+10FFFF.
  EXPECT_THROW(CheckUtf8("\xc0\xaf", "o"), InputError);
  EXPECT_THROW(CheckUtf8("\xed\xa0\x80", "s"), InputError);
  EXPECT_THROW(CheckUtf8("\xf4\x90\x80\x80", "h"), InputError);
  // Well-formed UTF-8 of one to four bytes passes and parses.
  const toml::value ok = ParseToml("name = 'H\xc3\xb6he \xe2\x82\xac \xf0\x9f\x9b\xa9'\n", "u");
  EXPECT_EQ(toml::find<std::string>(ok, "name"), "H\xc3\xb6he \xe2\x82\xac \xf0\x9f\x9b\xa9");
}

TEST(TomlReader, SyntaxErrorsNameFileLineAndColumnWithoutToml11sPrefix) {
  const std::string m = ErrorOf([] { ParseToml("a = 1\nb = = 3\n", "s.toml"); });
  ExpectStartsWith(m, "s.toml:2:");
  ExpectContains(m, "invalid TOML: ");
  EXPECT_EQ(m.find("[error]"), std::string::npos) << m;
}

TEST(TomlReader, UnknownKeysFailAtTheKeyWithTheNearestSpelling) {
  const std::string text = "[options]\nmax_iterations = 3\n  max_iteration = 4\n";
  const TomlReader r(text, "o.toml", ".");
  const toml::value& o = r.root().at("options");
  EXPECT_NO_THROW(r.AllowKeys(o, {"max_iterations", "max_iteration"}, "[options]"));
  const std::string m = ErrorOf([&] {
    r.AllowKeys(o, {"max_iterations", "substeps"}, "[options]");
  });
  EXPECT_EQ(m,
            "o.toml:3:3: unknown key 'max_iteration' in [options] (did you mean "
            "'max_iterations'? allowed: max_iterations, substeps)");
  // Nothing close: the list alone.
  const std::string far = ErrorOf([&] { r.AllowKeys(o, {"substeps"}, "[options]"); });
  ExpectContains(far, "unknown key 'max_iterations' in [options] (allowed: substeps)");
  EXPECT_EQ(far.find("did you mean"), std::string::npos) << far;
  // A value that is not a table.
  const TomlReader s("options = 3\n", "t.toml", ".");
  EXPECT_EQ(ErrorOf([&] { s.AllowKeys(s.root().at("options"), {"a"}, "[options]"); }),
            "t.toml:1:11: [options] must be a table, found an integer");
}

TEST(TomlReader, NearestSpellingTakesOneOrTwoEditsIncludingASwap) {
  const std::vector<std::string> keys = {"model", "method", "first_sample", "break_frequency"};
  EXPECT_EQ(NearestSpelling("modle", keys), "model");
  EXPECT_EQ(NearestSpelling("fist_sample", keys), "first_sample");
  EXPECT_EQ(NearestSpelling("break_frequncy", keys), "break_frequency");
  EXPECT_EQ(NearestSpelling("xyz", keys), "");
  EXPECT_EQ(NearestSpelling("mo", {"me"}), "");  // one edit of two letters is not close
}

TEST(TomlReader, TypedScalarsNameTheKeyPathAndWhatWasFound) {
  const std::string text =
      "a = 'x'\nb = 4294967297\nc = nan\nd = inf\ne = 1.5\nf = 3\ng = true\nh = [1, 'x']\n";
  const TomlReader r(text, "v.toml", ".");
  const toml::value& t = r.root();
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("a"), "opt.a"); }),
            "v.toml:1:5: opt.a must be a number, found a string");
  EXPECT_EQ(ErrorOf([&] { r.Integer(t.at("b"), "opt.b"); }),
            "v.toml:2:5: opt.b = 4294967297 is out of range");
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("c"), "opt.c"); }), "v.toml:3:5: opt.c is NaN");
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("d"), "opt.d"); }),
            "v.toml:4:5: opt.d must be finite, got inf");
  EXPECT_TRUE(std::isinf(r.Number(t.at("d"), "opt.d", /*allow_infinite=*/true)));
  EXPECT_EQ(ErrorOf([&] { r.Integer(t.at("e"), "opt.e"); }),
            "v.toml:5:5: opt.e must be an integer, found a float");
  EXPECT_EQ(r.Number(t.at("f"), "opt.f"), 3.0);
  EXPECT_EQ(r.Integer(t.at("f"), "opt.f"), 3);
  EXPECT_TRUE(r.Bool(t.at("g"), "opt.g"));
  EXPECT_EQ(ErrorOf([&] { r.Bool(t.at("f"), "opt.f"); }),
            "v.toml:6:5: opt.f must be true or false, found an integer");
  EXPECT_EQ(ErrorOf([&] { r.String(t.at("g"), "opt.g"); }),
            "v.toml:7:5: opt.g must be a string, found a boolean");
  EXPECT_EQ(ErrorOf([&] { r.Numbers(t.at("h"), "opt.h"); }),
            "v.toml:8:9: opt.h[2] must be a number, found a string");
  EXPECT_EQ(ErrorOf([&] { r.Strings(t.at("h"), "opt.h"); }),
            "v.toml:8:6: opt.h[1] must be a string, found an integer");
  EXPECT_EQ(ErrorOf([&] { r.Numbers(t.at("f"), "opt.f"); }),
            "v.toml:6:5: opt.f must be an array of numbers, found an integer");
  const std::string needs = ErrorOf([&] { r.Require(t, "z", "the file"); });
  ExpectStartsWith(needs, "v.toml:");
  ExpectContains(needs, ": the file needs z");
}

TEST(TomlReader, RangesOfNumbersAndIntegers) {
  const TomlReader r("step = 0.5\nzero = 0\nn = -2\nm = 9\n", "r.toml", ".");
  const toml::value& t = r.root();
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("step"), "options.step", NumberRange::Open(0, 0.1)); }),
            "r.toml:1:8: options.step must lie in (0, 0.1), got 0.5");
  EXPECT_EQ(r.Number(t.at("step"), "options.step", NumberRange::Closed(0, 0.5)), 0.5);
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("zero"), "x.sigma", NumberRange::Positive()); }),
            "r.toml:2:8: x.sigma must be > 0, got 0");
  EXPECT_EQ(r.Number(t.at("zero"), "x.sigma", NumberRange::NonNegative()), 0.0);
  EXPECT_EQ(ErrorOf([&] { r.Number(t.at("n"), "x", NumberRange::NonNegative()); }),
            "r.toml:3:5: x must be >= 0, got -2");
  EXPECT_EQ(ErrorOf([&] { r.Integer(t.at("n"), "seed", 0); }),
            "r.toml:3:5: seed must be >= 0, got -2");
  EXPECT_EQ(ErrorOf([&] { r.Integer(t.at("m"), "threads", 0, 8); }),
            "r.toml:4:5: threads must lie in [0, 8], got 9");
  EXPECT_EQ(ErrorOf([&] { r.Integer64(t.at("n"), "seed", 0); }),
            "r.toml:3:5: seed must be >= 0, got -2");
  EXPECT_EQ(FormatNumber(0.1), "0.1");
  EXPECT_EQ(FormatNumber(1.0 / 3.0), "0.3333333333333333");
}

TEST(TomlReader, EnumerationsListTheAllowedValues) {
  const TomlReader r("filter = 'kalman'\nn = 1\nok = 'heun'\n", "e.toml", ".");
  const toml::value& t = r.root();
  enum class M { kRk4, kHeun };
  const std::vector<std::pair<const char*, M>> choices = {{"rk4", M::kRk4}, {"heun", M::kHeun}};
  EXPECT_EQ(r.Choice(t.at("ok"), "options.integrator", choices), M::kHeun);
  EXPECT_EQ(ErrorOf([&] { r.Choice(t.at("filter"), "options.integrator", choices); }),
            "e.toml:1:10: options.integrator = \"kalman\" is not one of \"rk4\", \"heun\"");
  EXPECT_EQ(ErrorOf([&] { r.Choice(t.at("n"), "options.integrator", choices); }),
            "e.toml:2:5: options.integrator must be one of \"rk4\", \"heun\", found an integer");
}

TEST(TomlReader, PathsResolveAgainstTheFilesFolderAndExpandEnvironmentVariables) {
  ::setenv("MLID_TOML_READER_TEST_DIR", "/data/flights", 1);
  ::unsetenv("MLID_TOML_READER_TEST_UNSET");
  const TomlReader r(
      "a = 'rec.csv'\nb = '/abs/rec.csv'\nc = '${MLID_TOML_READER_TEST_DIR}/r.csv'\n"
      "d = '${MLID_TOML_READER_TEST_UNSET}/r.csv'\ne = '${OPEN'\nf = ''\n",
      "cases/p.toml", DirectoryOf("cases/p.toml"));
  const toml::value& t = r.root();
  EXPECT_EQ(r.ResolvePath(t.at("a"), "a"), "cases/rec.csv");
  EXPECT_EQ(r.ResolvePath(t.at("b"), "b"), "/abs/rec.csv");
  EXPECT_EQ(r.ResolvePath(t.at("c"), "c"), "/data/flights/r.csv");
  EXPECT_EQ(ErrorOf([&] { r.ResolvePath(t.at("d"), "record.file"); }),
            "cases/p.toml:4:5: record.file: environment variable 'MLID_TOML_READER_TEST_UNSET' is "
            "not set (used in '${MLID_TOML_READER_TEST_UNSET}/r.csv')");
  ExpectContains(ErrorOf([&] { r.ResolvePath(t.at("e"), "e"); }), "unterminated ${...}");
  ExpectContains(ErrorOf([&] { r.ResolvePath(t.at("f"), "f"); }), "f is empty");
  EXPECT_EQ(DirectoryOf("p.toml"), ".");
  EXPECT_EQ(DirectoryOf("/a/b/p.toml"), "/a/b");
}

// ${ENV} in a file other than a case file: the simulation file's model path.
TEST(TomlReader, EnvironmentPathsWorkInASimulationFile) {
  const std::filesystem::path dir =
      std::filesystem::temp_directory_path() / "mlid_toml_reader_test";
  std::filesystem::create_directories(dir / "models");
  {
    std::ofstream m(dir / "models" / "m.toml");
    m << "[parameters]\na = -1.0\n[states]\nx = 0.5\n[inputs]\nu = {}\n"
         "[dynamics]\nx = \"a * x + u\"\n[outputs]\ny = \"x\"\n";
    std::ofstream s(dir / "sim.toml");
    s << "[simulation]\nmodel = \"${MLID_TOML_READER_TEST_MODELS}/m.toml\"\n"
         "sample_time_s = 0.1\nduration_s = 1.0\n";
  }
  ::setenv("MLID_TOML_READER_TEST_MODELS", (dir / "models").c_str(), 1);
  const SimulationCase sc = LoadSimulationCase((dir / "sim.toml").string());
  EXPECT_EQ(sc.model.model->signature().parameters, std::vector<std::string>{"a"});
  ::unsetenv("MLID_TOML_READER_TEST_MODELS");
  const std::string m = ErrorOf([&] { LoadSimulationCase((dir / "sim.toml").string()); });
  ExpectStartsWith(m, (dir / "sim.toml").string() +
                          ":2:9: simulation.model: environment "
                          "variable 'MLID_TOML_READER_TEST_MODELS'");
}

TEST(TomlReader, EntriesComeInFileOrderAndFailAtPointsAtTheKeyOrTheTable) {
  const TomlReader r("[t]\nzeta = 1\nalpha = 2\nmid = 3\n", "f.toml", ".");
  const toml::value& t = r.root().at("t");
  std::vector<std::string> keys;
  for (const auto& e : TomlReader::Entries(t)) keys.push_back(e.first);
  EXPECT_EQ(keys, (std::vector<std::string>{"zeta", "alpha", "mid"}));
  ExpectStartsWith(ErrorOf([&] { r.FailAt(t, "mid", "m"); }), "f.toml:4:7: m");
  EXPECT_EQ(TomlReader::Find(t, "absent"), nullptr);
  EXPECT_EQ(TomlReader::Find(t.at("mid"), "x"), nullptr);
}

// The key an Options message is about: the entry after whose application (in file order)
// the check first gives the message, without searching the message for key names.
TEST(TomlReader, OffendingEntryIsTheKeyAfterWhichTheOptionsFirstGiveTheMessage) {
  struct Options {
    double a = 0.0, b = 0.0, c = 0.0;
  };
  auto check = [](const Options& o) {
    if (o.b < 0.0) return std::string("b must be >= 0");
    if (o.a + o.c > 3.0) return std::string("a + c must be <= 3");
    return std::string();
  };
  const TomlReader r("[o]\nbb = 1\na = 1\nb = -2\nc = 3\n", "o.toml", ".");
  auto apply = [&](const std::string& key, const toml::value& v, Options* o) {
    const double x = r.Number(v, key);
    if (key == "a") o->a = x;
    if (key == "b") o->b = x;
    if (key == "c") o->c = x;
  };
  const toml::value& t = r.root().at("o");
  // "b" is part of "bb", which comes first: the entry is b's all the same.
  EXPECT_EQ(&r.OffendingEntry(t, Options(), apply, check, "b must be >= 0"), &t.at("b"));
  // A rule on two keys points at the later of them in the file.
  const TomlReader r2("[o]\nc = 2\na = 2\n", "o2.toml", ".");
  const toml::value& t2 = r2.root().at("o");
  EXPECT_EQ(&r2.OffendingEntry(t2, Options(), apply, check, "a + c must be <= 3"), &t2.at("a"));
  // A message no entry produces (the start is already invalid): the table.
  Options bad;
  bad.b = -1.0;
  EXPECT_EQ(&r2.OffendingEntry(t2, bad, apply, check, "a + c must be <= 3"), &t2);
}

}  // namespace
}  // namespace mlid::internal
