// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/xml.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <limits>
#include <string>

#include "mlid/error.h"
#include "shared_schemas.h"

namespace mlid::xml {
namespace {

const std::string kSchemas = std::string(MLID_SOURCE_DIR) + "/../shared/schemas";

TEST(Xml, NodesAttributesTextAndLines) {
  const Document doc = Document::ParseString(
      "<?xml version=\"1.0\"?>\n<a x=\"1\">\n  <b>one<!-- not text --> two</b>\n"
      "  <c/>\n  <b y=\"&amp;\">three</b>\n</a>\n",
      "t.xml");
  const Node root = doc.root();
  EXPECT_EQ(root.name(), "a");
  EXPECT_EQ(root.line(), 2);
  EXPECT_EQ(root.AttributeOr("x", ""), "1");
  EXPECT_FALSE(root.Attribute("z").has_value());
  ASSERT_EQ(root.Children().size(), 3u);
  ASSERT_EQ(root.Children("b").size(), 2u);
  EXPECT_EQ(root.Child("b").Text(), "one two");
  EXPECT_EQ(root.Child("b").line(), 3);
  EXPECT_EQ(root.Children("b")[1].AttributeOr("y", ""), "&");
  EXPECT_FALSE(static_cast<bool>(root.Child("missing")));
  EXPECT_EQ(root.Child("missing").Text(), "");
}

TEST(Xml, MalformedXmlNamesFileAndLine) {
  try {
    Document::ParseString("<a>\n<b>\n</a>\n", "broken.xml");
    FAIL() << "accepted malformed XML";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("broken.xml:3:"), std::string::npos) << e.what();
  }
  try {
    Document::ParseFile("/nonexistent/file.xml");
    FAIL() << "opened a missing file";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/file.xml"), std::string::npos);
  }
}

TEST(Xml, SchemaAndDtdValidation) {
  MLID_REQUIRE_SHARED_SCHEMAS();
  const ValidationResult c172 =
      ValidateSchema(kSchemas + "/jsbsim/example-c172x.xml", kSchemas + "/jsbsim/JSBSim.xsd");
  EXPECT_TRUE(c172.valid) << c172.Message();
  const ValidationResult bad = ValidateSchema("<fdm_config name=\"x\">\n<metrics/>\n</fdm_config>",
                                              kSchemas + "/jsbsim/JSBSim.xsd", true, "bad.xml");
  EXPECT_FALSE(bad.valid);
  EXPECT_NE(bad.Message().find("bad.xml:"), std::string::npos) << bad.Message();
  // A published DAVE-ML example (it includes MathML through the catalog).
  const ValidationResult dml =
      ValidateDtd(kSchemas + "/daveml/examples/basic_functions.dml",
                  kSchemas + "/daveml/DAVEfunc.dtd", kSchemas + "/daveml/catalog.xml");
  EXPECT_TRUE(dml.valid) << dml.Message();
  const ValidationResult bad_dml = ValidateDtd(
      "<DAVEfunc xmlns=\"http://daveml.org/2010/DAVEML\">\n<variableDef/>\n</DAVEfunc>",
      kSchemas + "/daveml/DAVEfunc.dtd", kSchemas + "/daveml/catalog.xml", true, "bad.dml");
  EXPECT_FALSE(bad_dml.valid);
  EXPECT_THROW(ValidateSchema("<a/>", "/nonexistent.xsd", true), InputError);
}

TEST(Xml, NumbersAndEscapes) {
  const std::vector<double> v = ParseNumberList(" 1, 2.5\n -3e-2 ;4 ", "f", 7, "data");
  ASSERT_EQ(v.size(), 4u);
  EXPECT_EQ(v[2], -3e-2);
  try {
    ParseNumberList("1 2\n3 x4", "f", 7, "data");
    FAIL() << "accepted a non-number";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("f:8: data"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("'x4'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ParseNumber("nan", "f", 1, "v"), InputError);
  EXPECT_THROW(ParseNumber("1 2", "f", 1, "v"), InputError);
  for (double x : {0.1, 1.0 / 3.0, -2.5e-300, 6.02214076e23, 4.4482216152605}) {
    EXPECT_EQ(std::strtod(FormatExact(x).c_str(), nullptr), x) << FormatExact(x);
  }
  EXPECT_EQ(FormatExact(0.1), "0.1");
  EXPECT_EQ(Escape("a<b & \"c\" 'd'>"), "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;");
}

// The message of the InputError `f` throws ("" when it throws none).
template <typename F>
std::string ErrorOf(F f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

TEST(Xml, IncreasingBreakpoints) {
  EXPECT_EQ(ErrorOf([] { CheckIncreasing({1.0, 2.0, 3.5}, "f", {4}, "bpVals"); }), "");
  EXPECT_EQ(ErrorOf([] { CheckIncreasing({}, "f", {4}, "bpVals"); }), "");
  // One line for all values, and one line per value.
  EXPECT_EQ(ErrorOf([] {
              CheckIncreasing({1.0, 2.0, 2.0}, "f", {4}, "bpVals");
            }),
            "f:4: bpVals: breakpoints must be strictly increasing; 2 follows 2");
  EXPECT_EQ(ErrorOf([] {
              CheckIncreasing({0.0, 0.1, -1.0}, "f", {7, 8, 9}, "tableData");
            }),
            "f:9: tableData: breakpoints must be strictly increasing; -1 follows 0.1");
  EXPECT_NE(ErrorOf([] {
              CheckIncreasing({1.0, std::numeric_limits<double>::quiet_NaN()}, "f", {1}, "b");
            }),
            "");
}

TEST(Xml, ArgumentCounts) {
  EXPECT_EQ(ErrorOf([] { CheckArgumentCount("sin", 1, 1, 1, "f", 3); }), "");
  EXPECT_EQ(ErrorOf([] { CheckArgumentCount("plus", 1, -1, 9, "f", 3); }), "");
  EXPECT_EQ(ErrorOf([] { CheckArgumentCount("sin", 1, 1, 2, "f", 3); }),
            "f:3: <sin> takes 1 arguments, found 2");
  EXPECT_EQ(ErrorOf([] { CheckArgumentCount("minus", 1, 2, 3, "f", 3); }),
            "f:3: <minus> takes 1 or more arguments, found 3");
  EXPECT_EQ(ErrorOf([] { CheckArgumentCount("sum", 1, -1, 0, "f", 5); }),
            "f:5: <sum> takes 1 or more arguments, found 0");
}

TEST(Xml, RequiredChild) {
  const Document doc = Document::ParseString("<a>\n  <b>x</b>\n  <c/>\n</a>", "t.xml");
  EXPECT_EQ(RequiredChild(doc.root(), "b", "t.xml", "<a>").Text(), "x");
  EXPECT_EQ(RequiredChild(doc.root(), "c", "t.xml", "<a>").line(), 3);
  EXPECT_EQ(ErrorOf([&] { RequiredChild(doc.root(), "d", "t.xml", "<a>"); }),
            "t.xml:1: <a> without <d>");
}

}  // namespace
}  // namespace mlid::xml
