// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_REPORT_H_
#define MLID_REPORT_H_

#include <limits>
#include <optional>
#include <string>
#include <variant>
#include <vector>

namespace mlid {

/// The report room: a small document model (title, sections, paragraphs, tables with
/// units, plots) and its two renderings, one self-contained HTML file that reads offline
/// and a Markdown twin beside it for text-only use (docs/report.md).
///
/// The document knows nothing about estimation: the builders of report/run_reports.h
/// fill it from the results of `mlid estimate`, `predict`, `smooth` and `aerodb`, and a
/// new command writes its own report the same way:
///
///   report::Document doc;
///   doc.title = "mlid gap: simulator.toml";
///   doc.status.push_back({"the derivative fit did not converge", report::Emphasis::kError});
///   report::Section& where = doc.AddSection("Where the gap lies");
///   where.Add(report::Paragraph{"..."});
///   report::Plot plot;  // a time series: x = t [s], one line per series
///   plot.title = "q, record 1"; plot.x_label = "t [s]"; plot.y_label = "q [rad/s]";
///   plot.x.assign(t.data(), t.data() + t.size());  // std::vector<double>
///   plot.series.push_back({"measured", z});      // as many values as x
///   plot.series.push_back(report::Series::Band("±2σ", 0.0, 2.0 * sigma));
///   where.Add(plot);
///   report::WriteReport(doc, "gap.html");  // gap.html and gap.md
///
/// The plots are drawn in the browser by dygraphs (Debian's libjs-dygraphs), whose
/// script and style sheet are copied into each HTML file when it is written; the data
/// are embedded as JSON (numbers to HtmlOptions::significant_digits, NaN and ±inf as
/// null, a gap in the line). No SVG or canvas drawing of mlid's own.
namespace report {

/// How a paragraph is shown: plain text, a note, or a flag the reader must not miss
/// (warnings and errors are boxed in colour in the HTML and marked in the Markdown).
enum class Emphasis { kNormal, kNote, kWarning, kError };

/// A paragraph of text (escaped when rendered: any characters are safe).
struct Paragraph {
  std::string text;
  Emphasis emphasis = Emphasis::kNormal;
  /// Monospaced, line breaks kept (a report printed by the library, a formula).
  bool preformatted = false;
};

/// One cell of a table.
struct Cell {
  /// How a cell stands out: the value to quote (bold), or a flagged value (a warning
  /// colour), or a value that is wrong or missing for a reason the table states.
  enum class Mark { kNone, kQuoted, kWarning, kError };
  std::string text;
  Mark mark = Mark::kNone;
  /// A heat-map cell: a value in [-1, 1] (a correlation) that colours the cell's
  /// background, blue for −1, white for 0, red for +1; nullopt (or NaN) uncoloured.
  std::optional<double> heat;
};

/// A table column: a name and the unit of its cells ("" for none, "-" dimensionless).
struct Column {
  std::string name;
  std::string unit;
};

/// A table: columns with units, rows of cells (each row as long as `columns`; a shorter
/// row is padded with empty cells, a longer one is an error at render time).
struct Table {
  std::string caption;
  std::vector<Column> columns;
  std::vector<std::vector<Cell>> rows;
  /// Adds a row of plain cells.
  void AddRow(const std::vector<std::string>& cells);
};

/// One line of a plot.
struct Series {
  std::string name;
  /// One value per Plot::x (NaN or ±inf: no point, a gap in the line); empty when
  /// `constant` is set.
  std::vector<double> y;
  /// A series with the same value at every x (a reference line, the centre of a
  /// confidence band): written once, expanded in the browser.
  std::optional<double> constant;
  /// Time series (Plot::Kind::kTimeSeries): the half-width of a shaded band y ± band
  /// drawn around the line (one per x, or one value in `band_constant`); x-y plots
  /// (kErrorBars): the standard deviation σ of each point, drawn as ±σ bars. Empty and
  /// NaN: no band.
  std::vector<double> band;
  std::optional<double> band_constant;
  /// Points only, no line: markers (filled cells, flagged jumps).
  bool points_only = false;

  /// A band of half-width `half_width` around the constant `centre` (the ±2σ strip of a
  /// residual, the ±1.96/√N whiteness band of an autocorrelation).
  static Series Band(const std::string& name, double centre, double half_width);
};

/// A plot drawn by dygraphs: one x vector and named series over it.
struct Plot {
  enum class Kind {
    /// Lines over x (time histories, autocorrelations, iteration histories), optional
    /// shaded bands (dygraphs customBars).
    kTimeSeries,
    /// Points with ±σ error bars joined by lines (dygraphs errorBars with sigma 1): a
    /// derivative against a grid variable.
    kErrorBars,
  };
  Kind kind = Kind::kTimeSeries;
  /// Element id in the HTML and the plot's key in the self-check; unique in the document.
  /// Empty: "plot-N" by order of appearance.
  std::string id;
  std::string title;
  /// Axis labels, with their units ("t [s]", "alpha [rad]").
  std::string x_label;
  std::string y_label;
  /// Increasing x values; every series has one value per x.
  std::vector<double> x;
  std::vector<Series> series;
  bool log_y = false;
  /// Draw a point on every sample (for short series such as the iteration history).
  bool draw_points = false;
  int height_px = 220;
  /// One line under the plot (what is shown and how to read it); also in the Markdown.
  std::string caption;
};

struct Section;
/// The things a section holds, in order.
using Block = std::variant<Paragraph, Table, Plot>;

/// A titled section: blocks, then subsections (rendered as nested headings).
struct Section {
  std::string title;
  std::vector<Block> blocks;
  std::vector<Section> subsections;
  void Add(Block block) { blocks.push_back(std::move(block)); }
  Section& AddSection(const std::string& title);
};

/// A whole report.
struct Document {
  std::string title;
  /// Lines under the title: the command, the input files, the version, the time.
  std::vector<std::string> lines;
  /// Shown at the top, before any section, in the order given: what the reader must
  /// know before believing a number (a fit that did not converge, warnings, deleted
  /// samples, flagged records). A report never claims more than its run has.
  std::vector<Paragraph> status;
  std::vector<Section> sections;
  Section& AddSection(const std::string& title);
};

/// How the HTML is written.
struct HtmlOptions {
  /// The dygraphs script and style sheet copied into the file; "" means the ones found
  /// when mlid was configured (CMake MLID_DYGRAPHS_JS / MLID_DYGRAPHS_CSS, default
  /// /usr/share/javascript/dygraphs/dygraph.min.{js,css} of Debian's libjs-dygraphs),
  /// or those under $MLID_DYGRAPHS_DIR when that environment variable is set.
  std::string dygraphs_js;
  std::string dygraphs_css;
  /// Significant digits of the plotted numbers (7: float precision, a small file);
  /// range [3, 17].
  int significant_digits = 7;
};

/// Number text of the data: %.{digits}g, "null" for NaN and ±inf (JSON has no NaN).
std::string JsonNumber(double value, int significant_digits = 7);
/// `text` as a JSON string literal (quotes, backslashes and control characters escaped,
/// and "<" as \u003c so that no "</script>" can close the data block).
std::string JsonString(const std::string& text);
/// A table's number text: %.{digits}g, "-" for NaN and ±inf (a value the run does not
/// report).
std::string TableNumber(double value, int significant_digits = 4);
/// `text` with &, <, >, " and ' escaped for HTML text and attribute values.
std::string EscapeHtml(const std::string& text);

/// The HTML page: a table of contents, the sections, and each plot's data as JSON in one
/// <script type="application/json"> block. When every plot is drawn the page writes a
/// self-check into <pre id="mlid-selfcheck">: {"plots": [{"id", "series", "points"}],
/// "errors": [...]}, the series and point counts read back from the Dygraph objects and
/// the script errors and console errors collected while drawing (the browser test,
/// tests/browser/, reads it). Throws InputError when the dygraphs files cannot be read
/// (naming the path and the Debian package), and std::invalid_argument for a document
/// that breaks the rules above (a series of the wrong length, a duplicate plot id).
std::string RenderHtml(const Document& document, const HtmlOptions& options = {});

/// The Markdown twin: the same title, status, sections, paragraphs and tables (units in
/// the headers); each plot becomes one line naming its title, series and points, with its
/// caption. Readable as plain text.
std::string RenderMarkdown(const Document& document);

/// The Markdown path beside an HTML path: the extension .html or .htm replaced by .md
/// ("fit.html" → "fit.md"); ".md" appended to any other name.
std::string MarkdownPath(const std::string& html_path);

/// Writes RenderHtml to `html_path` and RenderMarkdown to MarkdownPath(html_path).
/// Throws InputError naming the file when one cannot be written, or when the dygraphs
/// files are missing.
void WriteReport(const Document& document, const std::string& html_path,
                 const HtmlOptions& options = {});

}  // namespace report
}  // namespace mlid

#endif  // MLID_REPORT_H_
