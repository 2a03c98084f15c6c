// SPDX-License-Identifier: Apache-2.0
#include "mlid/aerodb/daveml.h"

#include <dirent.h>
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "mlid/aerodb/xml.h"
#include "mlid/error.h"

namespace mlid {
namespace {

const std::string kSchemas = std::string(MLID_SOURCE_DIR) + "/../shared/schemas/daveml";

std::vector<std::string> Examples() {
  std::vector<std::string> files;
  const std::string dir = kSchemas + "/examples";
  if (DIR* d = opendir(dir.c_str())) {
    while (dirent* e = readdir(d)) {
      const std::string name = e->d_name;
      if (name.size() > 4 && name.substr(name.size() - 4) == ".dml")
        files.push_back(dir + "/" + name);
    }
    closedir(d);
  }
  std::sort(files.begin(), files.end());
  return files;
}

std::string ExpectInputError(const std::string& text) {
  try {
    DaveModel::ReadString(text, "bad.dml");
  } catch (const InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError for:\n" << text;
  return {};
}

const char* kHead =
    "<?xml version=\"1.0\"?>\n<DAVEfunc xmlns=\"http://daveml.org/2010/DAVEML\">\n"
    "<fileHeader><author name=\"t\" org=\"t\"/><creationDate date=\"2026-01-01\"/></fileHeader>\n";

// Every published example with checkData passes it; the others load.
TEST(DaveMlReader, PublishedExamplesPassTheirCheckData) {
  const std::vector<std::string> files = Examples();
  ASSERT_GE(files.size(), 20u) << "examples missing under " << kSchemas;
  int with_checks = 0, shots = 0, signals = 0;
  for (const std::string& file : files) {
    SCOPED_TRACE(file);
    if (file.find("uncertain_correl_variables.dml") != std::string::npos) {
      // The published file holds 9 values for 8 breakpoints: refused, with its line.
      try {
        DaveModel::ReadFile(file);
        ADD_FAILURE() << "the 9-for-8 table was accepted";
      } catch (const InputError& e) {
        EXPECT_NE(std::string(e.what()).find("uncertain_correl_variables.dml:46:"),
                  std::string::npos)
            << e.what();
        EXPECT_NE(std::string(e.what()).find("expected 8 values"), std::string::npos) << e.what();
      }
      continue;
    }
    DaveModel model = DaveModel::ReadFile(file);
    if (model.check_shot_count() == 0) continue;
    ++with_checks;
    const DaveCheckSummary summary = model.RunCheckData();
    EXPECT_TRUE(summary.passed()) << summary.Report();
    EXPECT_GT(summary.signals, 0);
    shots += summary.shots;
    signals += summary.signals;
  }
  EXPECT_EQ(with_checks, 12);
  EXPECT_EQ(shots, 113);  // every staticShot of the twelve files
  EXPECT_GT(signals, 200);
}

// A hand-computed value of a table example, independently of its checkData.
TEST(DaveMlReader, GriddedTableByHand) {
  DaveModel model = DaveModel::ReadFile(kSchemas + "/examples/aero_cm.dml");
  // MACH 0.6 (between 0.5 and 0.7), alpha 7.5 (between 5 and 10):
  // row 0.5: -0.043944 + 0.5(-0.112497 + 0.043944); row 0.7 likewise; then average.
  const double r05 = -0.043944 + 0.5 * (-0.112497 + 0.043944);
  const double r07 = -0.060939 + 0.5 * (-0.119414 + 0.060939);
  EXPECT_NEAR(model.Evaluate({{"MACH", 0.6}, {"ALPHA_TOT_D", 7.5}}, "CLM_sym"), 0.5 * (r05 + r07),
              1e-15);
  // Outside the grid the table holds its edge value (extrapolate="neither").
  EXPECT_NEAR(model.Evaluate({{"MACH", 2.0}, {"ALPHA_TOT_D", 50.0}}, "CLM_sym"), -0.466272, 1e-15);
  // The simplest form (independentVarPts): CL at alpha = 2 deg.
  DaveModel simple = DaveModel::ReadFile(kSchemas + "/examples/simplest_aero.dml");
  EXPECT_NEAR(simple.Evaluate({{"alpdeg", 2.0}}, "cl"), 0.3, 1e-15);
}

TEST(DaveMlReader, BadInputNamesFileAndLine) {
  std::string m = ExpectInputError(std::string(kHead) + "<variableDef name=\"a\" varID=\"a\"");
  EXPECT_NE(m.find("bad.dml:"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"x\" varID=\"x\" units=\"\"/>\n"
                       "<variableDef name=\"y\" varID=\"y\" units=\"\">\n"
                       "<calculation><math><apply><sinh/><ci>x</ci></apply></math></calculation>"
                       "</variableDef></DAVEfunc>");
  EXPECT_NE(m.find("bad.dml:6"), std::string::npos) << m;
  EXPECT_NE(m.find("sinh"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"y\" varID=\"y\" units=\"\">\n"
                       "<calculation><math><apply><plus/><ci>nosuch</ci><cn>1</cn></apply></math>"
                       "</calculation></variableDef></DAVEfunc>");
  EXPECT_NE(m.find("nosuch"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:5"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<breakpointDef bpID=\"B\">\n<bpVals>0, 2, 1</bpVals></breakpointDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("strictly increasing"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:5"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"a\" varID=\"a\" units=\"\">\n"
                       "<calculation><math><ci>b</ci></math></calculation></variableDef>\n"
                       "<variableDef name=\"b\" varID=\"b\" units=\"\">\n"
                       "<calculation><math><ci>a</ci></math></calculation></variableDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("depends on itself"), std::string::npos) << m;

  m = ExpectInputError(std::string(kHead) +
                       "<variableDef name=\"x\" varID=\"x\" units=\"\"/>"
                       "<variableDef name=\"y\" varID=\"y\" units=\"\"/>"
                       "<breakpointDef bpID=\"B\"><bpVals>0 1</bpVals></breakpointDef>\n"
                       "<griddedTableDef gtID=\"T\"><breakpointRefs><bpRef bpID=\"B\"/>"
                       "</breakpointRefs>\n<dataTable>1 2 3</dataTable></griddedTableDef>"
                       "</DAVEfunc>");
  EXPECT_NE(m.find("expected 2 values"), std::string::npos) << m;
  EXPECT_NE(m.find("bad.dml:6"), std::string::npos) << m;
}

// An input left unset is reported, never silently used.
TEST(DaveMlReader, UnsetInputIsReported) {
  DaveModel model = DaveModel::ReadFile(kSchemas + "/examples/aero_cm.dml");
  std::vector<double> values = model.InitialValues();
  values[model.Find("MACH")] = 0.6;
  std::string message;
  EXPECT_FALSE(model.Evaluate(&values, &message));
  EXPECT_NE(message.find("ALPHA_TOT_D"), std::string::npos) << message;
}

}  // namespace
}  // namespace mlid
