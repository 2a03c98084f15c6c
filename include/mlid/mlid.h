// SPDX-License-Identifier: Apache-2.0
// The umbrella header: everything public in mlid.
#ifndef MLID_MLID_H_
#define MLID_MLID_H_

#include "mlid/aerodb/aero_database.h"
#include "mlid/aircraft/derivative_set_io.h"
#include "mlid/aircraft/froude.h"
#include "mlid/autodiff_model.h"
#include "mlid/case_file.h"
#include "mlid/error.h"
#include "mlid/estimation.h"
#include "mlid/expression.h"
#include "mlid/filter_error.h"
#include "mlid/gauss_newton.h"
#include "mlid/integrator.h"
#include "mlid/io/ascii_reader.h"
#include "mlid/io/csv_reader.h"
#include "mlid/io/mat_reader.h"
#include "mlid/io/record_writer.h"
#include "mlid/kalman.h"
#include "mlid/manoeuvre.h"
#include "mlid/model.h"
#include "mlid/model_file.h"
#include "mlid/output_error.h"
#include "mlid/parameters.h"
#include "mlid/record.h"
#include "mlid/result_json.h"
#include "mlid/segment.h"
#include "mlid/simulation.h"
#include "mlid/simulation_case.h"
#include "mlid/sparse_solve.h"
#include "mlid/start_search.h"
#include "mlid/statistics.h"
#include "mlid/units.h"
#include "mlid/version.h"

#endif  // MLID_MLID_H_
