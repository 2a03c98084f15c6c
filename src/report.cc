// SPDX-License-Identifier: Apache-2.0
#include "mlid/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <set>
#include <sstream>
#include <stdexcept>

#include "mlid/error.h"

#ifndef MLID_DYGRAPHS_JS
#define MLID_DYGRAPHS_JS ""
#endif
#ifndef MLID_DYGRAPHS_CSS
#define MLID_DYGRAPHS_CSS ""
#endif

namespace mlid {
namespace report {

void Table::AddRow(const std::vector<std::string>& cells) {
  std::vector<Cell> row;
  row.reserve(cells.size());
  for (const std::string& c : cells) row.push_back({c, Cell::Mark::kNone, std::nullopt});
  rows.push_back(std::move(row));
}

Series Series::Band(const std::string& name, double centre, double half_width) {
  Series s;
  s.name = name;
  s.constant = centre;
  s.band_constant = half_width;
  return s;
}

Section& Section::AddSection(const std::string& title) {
  subsections.push_back({});
  subsections.back().title = title;
  return subsections.back();
}

Section& Document::AddSection(const std::string& title) {
  sections.push_back({});
  sections.back().title = title;
  return sections.back();
}

std::string JsonNumber(double value, int significant_digits) {
  if (!std::isfinite(value)) return "null";
  char buffer[40];
  std::snprintf(buffer, sizeof(buffer), "%.*g", significant_digits, value);
  return buffer;
}

std::string TableNumber(double value, int significant_digits) {
  if (!std::isfinite(value)) return "-";
  char buffer[40];
  std::snprintf(buffer, sizeof(buffer), "%.*g", significant_digits, value);
  return buffer;
}

std::string JsonString(const std::string& text) {
  std::string out = "\"";
  for (const char ch : text) {
    const unsigned char c = static_cast<unsigned char>(ch);
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\r':
        out += "\\r";
        break;
      case '\t':
        out += "\\t";
        break;
      case '<':
        out += "\\u003c";
        break;
      case '>':
        out += "\\u003e";
        break;
      case '&':
        out += "\\u0026";
        break;
      default:
        if (c < 0x20) {
          char buffer[8];
          std::snprintf(buffer, sizeof(buffer), "\\u%04x", c);
          out += buffer;
        } else {
          out += ch;
        }
    }
  }
  return out + "\"";
}

std::string EscapeHtml(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string MarkdownPath(const std::string& html_path) {
  const size_t slash = html_path.find_last_of('/');
  const size_t dot = html_path.find_last_of('.');
  if (dot != std::string::npos && (slash == std::string::npos || dot > slash)) {
    std::string ext = html_path.substr(dot);
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    if (ext == ".html" || ext == ".htm") return html_path.substr(0, dot) + ".md";
  }
  return html_path + ".md";
}

namespace {

// ---- checks shared by both renderings ------------------------------------------------

void CheckPlot(const Plot& p, std::set<std::string>* ids) {
  const std::string where = "report plot '" + p.id + "' (" + p.title + ")";
  if (!ids->insert(p.id).second) throw std::invalid_argument(where + ": duplicate plot id");
  std::set<std::string> names{p.x_label};
  for (const Series& s : p.series) {
    if (!names.insert(s.name).second) {
      throw std::invalid_argument(where + ": two series (or the x axis) are named '" + s.name +
                                  "'");
    }
    if (!s.constant && s.y.size() != p.x.size()) {
      throw std::invalid_argument(where + ": series '" + s.name + "' has " +
                                  std::to_string(s.y.size()) + " values for " +
                                  std::to_string(p.x.size()) + " x values");
    }
    if (!s.band.empty() && s.band.size() != p.x.size()) {
      throw std::invalid_argument(where + ": the band of series '" + s.name + "' has " +
                                  std::to_string(s.band.size()) + " values for " +
                                  std::to_string(p.x.size()) + " x values");
    }
  }
}

// Plot ids: the given ones, "plot-N" for the others (N counts the plots in order).
void AssignIds(std::vector<Section>* sections, int* counter) {
  for (Section& s : *sections) {
    for (Block& b : s.blocks) {
      if (Plot* p = std::get_if<Plot>(&b)) {
        ++*counter;
        if (p->id.empty()) p->id = "plot-" + std::to_string(*counter);
      }
    }
    AssignIds(&s.subsections, counter);
  }
}

void CheckSections(const std::vector<Section>& sections, std::set<std::string>* ids) {
  for (const Section& s : sections) {
    for (const Block& b : s.blocks) {
      if (const Plot* p = std::get_if<Plot>(&b)) CheckPlot(*p, ids);
      if (const Table* t = std::get_if<Table>(&b)) {
        for (const auto& row : t->rows) {
          if (row.size() > t->columns.size()) {
            throw std::invalid_argument("report table '" + t->caption + "': a row has " +
                                        std::to_string(row.size()) + " cells for " +
                                        std::to_string(t->columns.size()) + " columns");
          }
        }
      }
    }
    CheckSections(s.subsections, ids);
  }
}

Document Prepared(const Document& document) {
  Document d = document;
  int counter = 0;
  AssignIds(&d.sections, &counter);
  std::set<std::string> ids;
  CheckSections(d.sections, &ids);
  return d;
}

// ---- HTML ------------------------------------------------------------------------------

std::string ReadWhole(const std::string& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (path.empty() || !in) {
    throw InputError("report: cannot read the dygraphs " + what + " '" + path +
                     "' that the HTML report embeds: install Debian's libjs-dygraphs "
                     "(/usr/share/javascript/dygraphs/), set MLID_DYGRAPHS_DIR to the folder "
                     "holding dygraph.min.js and dygraph.min.css, or configure mlid with "
                     "-DMLID_DYGRAPHS_JS=... -DMLID_DYGRAPHS_CSS=...");
  }
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // The source map is not shipped in the file; drop the comment that points to it.
  const size_t map = text.rfind("sourceMappingURL=");
  if (map != std::string::npos) {
    const size_t start = text.rfind('\n', map);
    text.erase(start == std::string::npos ? 0 : start + 1);
  }
  // Text inside <script> or <style> must not close it.
  for (const char* end : {"</script", "</style", "</SCRIPT", "</STYLE"}) {
    if (text.find(end) != std::string::npos) {
      throw InputError("report: the dygraphs " + what + " '" + path + "' contains '" + end +
                       "' and cannot be embedded");
    }
  }
  return text;
}

void DygraphsPaths(const HtmlOptions& options, std::string* js, std::string* css) {
  *js = MLID_DYGRAPHS_JS;
  *css = MLID_DYGRAPHS_CSS;
  if (const char* dir = std::getenv("MLID_DYGRAPHS_DIR"); dir != nullptr && *dir != '\0') {
    *js = std::string(dir) + "/dygraph.min.js";
    *css = std::string(dir) + "/dygraph.min.css";
  }
  if (!options.dygraphs_js.empty()) *js = options.dygraphs_js;
  if (!options.dygraphs_css.empty()) *css = options.dygraphs_css;
}

const char* EmphasisClass(Emphasis e) {
  switch (e) {
    case Emphasis::kNormal:
      return "";
    case Emphasis::kNote:
      return "note";
    case Emphasis::kWarning:
      return "warning";
    case Emphasis::kError:
      return "error";
  }
  return "";
}

const char* EmphasisLabel(Emphasis e) {
  switch (e) {
    case Emphasis::kNormal:
      return "";
    case Emphasis::kNote:
      return "Note: ";
    case Emphasis::kWarning:
      return "Warning: ";
    case Emphasis::kError:
      return "Error: ";
  }
  return "";
}

const char* MarkClass(Cell::Mark m) {
  switch (m) {
    case Cell::Mark::kNone:
      return "";
    case Cell::Mark::kQuoted:
      return "quoted";
    case Cell::Mark::kWarning:
      return "flag";
    case Cell::Mark::kError:
      return "bad";
  }
  return "";
}

// Blue (−1) – white (0) – red (+1).
std::string HeatColour(double v) {
  v = std::max(-1.0, std::min(1.0, v));
  const int fade = static_cast<int>(std::lround(255.0 * (1.0 - std::abs(v))));
  char buffer[32];
  if (v >= 0) {
    std::snprintf(buffer, sizeof(buffer), "rgb(255,%d,%d)", fade, fade);
  } else {
    std::snprintf(buffer, sizeof(buffer), "rgb(%d,%d,255)", fade, fade);
  }
  return buffer;
}

void HtmlParagraph(const Paragraph& p, std::ostream& out) {
  const std::string cls = EmphasisClass(p.emphasis);
  if (p.preformatted) {
    out << "<pre" << (cls.empty() ? "" : " class=\"" + cls + "\"") << ">" << EscapeHtml(p.text)
        << "</pre>\n";
    return;
  }
  out << "<p" << (cls.empty() ? "" : " class=\"" + cls + "\"") << ">";
  if (p.emphasis != Emphasis::kNormal) out << "<b>" << EmphasisLabel(p.emphasis) << "</b>";
  out << EscapeHtml(p.text) << "</p>\n";
}

void HtmlTable(const Table& t, std::ostream& out) {
  bool heat = false;
  for (const auto& row : t.rows) {
    for (const Cell& c : row) heat = heat || c.heat.has_value();
  }
  out << "<div class=\"tablewrap\"><table" << (heat ? " class=\"heat\"" : "") << ">";
  if (!t.caption.empty()) out << "<caption>" << EscapeHtml(t.caption) << "</caption>";
  out << "<thead><tr>";
  for (const Column& c : t.columns) {
    out << "<th>" << EscapeHtml(c.name);
    if (!c.unit.empty()) out << "<br><span class=\"unit\">[" << EscapeHtml(c.unit) << "]</span>";
    out << "</th>";
  }
  out << "</tr></thead><tbody>\n";
  for (const auto& row : t.rows) {
    out << "<tr>";
    for (size_t j = 0; j < t.columns.size(); ++j) {
      const Cell empty;
      const Cell& c = j < row.size() ? row[j] : empty;
      std::string cls = MarkClass(c.mark);
      out << "<td";
      if (!cls.empty()) out << " class=\"" << cls << "\"";
      if (c.heat && std::isfinite(*c.heat)) {
        // Dark cells get white text; a marked cell an outline (its class colour is hidden).
        out << " style=\"background:" << HeatColour(*c.heat)
            << (std::abs(*c.heat) > 0.55 ? ";color:#fff" : "")
            << (c.mark != Cell::Mark::kNone ? ";font-weight:700;outline:2px solid #222;"
                                              "outline-offset:-3px"
                                            : "")
            << "\"";
      }
      out << ">" << EscapeHtml(c.text) << "</td>";
    }
    out << "</tr>\n";
  }
  out << "</tbody></table></div>\n";
}

void HtmlPlot(const Plot& p, std::ostream& out) {
  out << "<figure class=\"plot\"><div class=\"ptitle\">" << EscapeHtml(p.title) << "</div>"
      << "<div class=\"graph\" id=\"" << EscapeHtml(p.id) << "\" style=\"height:" << p.height_px
      << "px\"></div><div class=\"legend\" id=\"" << EscapeHtml(p.id) << "-legend\"></div>";
  if (!p.caption.empty()) out << "<figcaption>" << EscapeHtml(p.caption) << "</figcaption>";
  out << "</figure>\n";
}

void NumberArray(const std::vector<double>& v, int digits, std::ostream& out) {
  out << '[';
  for (size_t i = 0; i < v.size(); ++i) out << (i ? "," : "") << JsonNumber(v[i], digits);
  out << ']';
}

void PlotJson(const Plot& p, int digits, std::ostream& out) {
  out << "{\"id\":" << JsonString(p.id)
      << ",\"kind\":" << (p.kind == Plot::Kind::kErrorBars ? "\"e\"" : "\"t\"")
      << ",\"xl\":" << JsonString(p.x_label) << ",\"yl\":" << JsonString(p.y_label)
      << ",\"log\":" << (p.log_y ? "true" : "false")
      << ",\"pts\":" << (p.draw_points ? "true" : "false") << ",\"x\":";
  NumberArray(p.x, digits, out);
  out << ",\"s\":[";
  for (size_t j = 0; j < p.series.size(); ++j) {
    const Series& s = p.series[j];
    out << (j ? "," : "") << "{\"n\":" << JsonString(s.name);
    if (s.constant) {
      out << ",\"c\":" << JsonNumber(*s.constant, digits);
    } else {
      out << ",\"y\":";
      NumberArray(s.y, digits, out);
    }
    if (!s.band.empty()) {
      out << ",\"b\":";
      NumberArray(s.band, digits, out);
    } else if (s.band_constant) {
      out << ",\"bc\":" << JsonNumber(*s.band_constant, digits);
    }
    if (s.points_only) out << ",\"po\":true";
    out << '}';
  }
  out << "]}";
}

void HtmlSection(const Section& s, int level, const std::string& anchor, std::ostream& out,
                 std::vector<const Plot*>* plots) {
  const int h = std::min(level, 6);
  out << "<section><h" << h << " id=\"" << anchor << "\">" << EscapeHtml(s.title) << "</h" << h
      << ">\n";
  bool in_grid = false;
  for (const Block& b : s.blocks) {
    const Plot* p = std::get_if<Plot>(&b);
    if (p && !in_grid) out << "<div class=\"plots\">\n";
    if (!p && in_grid) out << "</div>\n";
    in_grid = p != nullptr;
    if (p) {
      HtmlPlot(*p, out);
      plots->push_back(p);
    } else if (const Paragraph* para = std::get_if<Paragraph>(&b)) {
      HtmlParagraph(*para, out);
    } else if (const Table* t = std::get_if<Table>(&b)) {
      HtmlTable(*t, out);
    }
  }
  if (in_grid) out << "</div>\n";
  for (size_t i = 0; i < s.subsections.size(); ++i) {
    HtmlSection(s.subsections[i], level + 1, anchor + "-" + std::to_string(i + 1), out, plots);
  }
  out << "</section>\n";
}

void HtmlToc(const std::vector<Section>& sections, const std::string& prefix, int depth,
             std::ostream& out) {
  if (sections.empty() || depth > 2) return;
  out << "<ul>";
  for (size_t i = 0; i < sections.size(); ++i) {
    const std::string anchor = prefix + std::to_string(i + 1);
    out << "<li><a href=\"#" << anchor << "\">" << EscapeHtml(sections[i].title) << "</a>";
    HtmlToc(sections[i].subsections, anchor + "-", depth + 1, out);
    out << "</li>";
  }
  out << "</ul>\n";
}

constexpr const char* kStyle = R"(
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:1.5em auto;max-width:1400px;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:1px solid #ccc;margin-top:1.6em}
.lines{color:#555;font-size:.9em}.lines div{font-family:monospace;white-space:pre-wrap}
p.note,p.warning,p.error{padding:.4em .7em;border-left:5px solid;margin:.4em 0}
p.note{border-color:#4a7ab5;background:#eef3fa}p.warning{border-color:#d39e00;background:#fff6dc}
p.error{border-color:#c0392b;background:#fdecea;font-size:1.05em}
pre{background:#f6f6f6;padding:.5em;overflow-x:auto;font-size:.85em;white-space:pre-wrap}
pre.error{background:#fdecea}pre.warning{background:#fff6dc}
.tablewrap{overflow-x:auto;margin:.6em 0}
table{border-collapse:collapse;font-size:.85em}caption{text-align:left;font-weight:600;padding:.2em 0}
th,td{border:1px solid #ccc;padding:.15em .45em;text-align:right;white-space:nowrap}
th{background:#f0f0f0;vertical-align:bottom}td:first-child,th:first-child{text-align:left}
.unit{font-weight:normal;color:#555}td.quoted{font-weight:700;background:#e6f4e6}
td.flag{background:#fff0c0}td.bad{background:#f8d0cc}
table.heat th{white-space:normal;overflow-wrap:anywhere;max-width:6em;font-size:.9em}
.plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(430px,1fr));gap:.8em 1.2em}
figure.plot{margin:0;min-width:0}.ptitle{font-weight:600;font-size:.9em}
.graph{width:100%}.legend{font-size:.75em;min-height:1.2em}figcaption{font-size:.75em;color:#555}
nav ul{margin:.2em 0}nav{font-size:.9em}
#mlid-selfcheck{display:none}
)";

// Collects script errors before anything else runs (the browser test reads them back).
constexpr const char* kErrorTrap = R"(
window.mlidErrors=[];
window.addEventListener('error',function(e){window.mlidErrors.push(String(e.message||e));});
(function(){var ce=console.error;console.error=function(){
window.mlidErrors.push(Array.prototype.join.call(arguments,' '));ce.apply(console,arguments);};})();
)";

// Draws every plot from the JSON block and writes the self-check.
constexpr const char* kDraw = R"(
(function(){
var out={plots:[],errors:window.mlidErrors};
var data;
try{data=JSON.parse(document.getElementById('mlid-data').textContent);}
catch(e){out.errors.push('data: '+e);data={plots:[]};}
data.plots.forEach(function(p){
 try{
  var n=p.x.length,eb=p.kind==='e';
  var bands=!eb&&p.s.some(function(s){return s.b!==undefined||s.bc!==undefined;});
  var rows=new Array(n);
  for(var i=0;i<n;i++){
   var r=[p.x[i]];
   for(var j=0;j<p.s.length;j++){
    var s=p.s[j];
    var y=s.y!==undefined?s.y[i]:s.c;
    var b=s.b!==undefined?s.b[i]:(s.bc!==undefined?s.bc:null);
    if(y===null||y===undefined){r.push(null);continue;}
    if(eb){r.push([y,b===null?0:b]);}
    else if(bands){r.push(b===null?[y,y,y]:[y-b,y,y+b]);}
    else{r.push(y);}
   }
   rows[i]=r;
  }
  var series={};
  p.s.forEach(function(s){if(s.po)series[s.n]={strokeWidth:0,drawPoints:true,pointSize:4};});
  var g=new Dygraph(document.getElementById(p.id),rows,{
   labels:[p.xl].concat(p.s.map(function(s){return s.n;})),
   xlabel:p.xl,ylabel:p.yl,customBars:bands,errorBars:eb,sigma:1.0,logscale:p.log,
   drawPoints:p.pts,series:series,legend:'always',labelsDiv:p.id+'-legend',
   connectSeparatedPoints:false,animatedZooms:false,
   axes:{y:{axisLabelWidth:62,axisLabelFormatter:function(v){return String(Number((+v).toPrecision(3)));}}},
   colors:['#1f77b4','#d62728','#2ca02c','#ff7f0e','#9467bd','#8c564b','#e377c2','#7f7f7f',
           '#bcbd22','#17becf']});
  out.plots.push({id:p.id,series:g.numColumns()-1,points:g.numRows()});
 }catch(e){out.errors.push('plot '+p.id+': '+e);}
});
document.getElementById('mlid-selfcheck').textContent=JSON.stringify(out);
document.body.setAttribute('data-mlid-drawn','1');
})();
)";

// ---- Markdown ----------------------------------------------------------------------------

// "**Warning:** " (CommonMark closes the bold only before the space).
std::string MarkdownLabel(Emphasis e) {
  std::string label = EmphasisLabel(e);
  if (label.empty()) return "";
  label.pop_back();
  return "**" + label + "** ";
}

std::string EscapeMarkdown(const std::string& text, bool in_table) {
  std::string out;
  for (const char c : text) {
    if (c == '\n') {
      out += in_table ? " " : "\n";
      continue;
    }
    if (c == '\\' || c == '`' || c == '*' || c == '<' || c == '>' || (in_table && c == '|')) {
      out += '\\';
    }
    out += c;
  }
  return out;
}

void MarkdownSection(const Section& s, int level, std::ostream& out) {
  out << std::string(static_cast<size_t>(std::min(level, 6)), '#') << ' '
      << EscapeMarkdown(s.title, false) << "\n\n";
  for (const Block& b : s.blocks) {
    if (const Paragraph* p = std::get_if<Paragraph>(&b)) {
      if (p->preformatted) {
        out << "```\n"
            << p->text << (p->text.empty() || p->text.back() != '\n' ? "\n" : "") << "```\n\n";
      } else if (p->emphasis == Emphasis::kNormal) {
        out << EscapeMarkdown(p->text, false) << "\n\n";
      } else {
        out << "> " << MarkdownLabel(p->emphasis) << EscapeMarkdown(p->text, false) << "\n\n";
      }
    } else if (const Table* t = std::get_if<Table>(&b)) {
      if (!t->caption.empty()) out << "**" << EscapeMarkdown(t->caption, false) << "**\n\n";
      if (t->columns.empty()) continue;
      out << '|';
      for (const Column& c : t->columns) {
        out << ' ' << EscapeMarkdown(c.name, true);
        if (!c.unit.empty()) out << " [" << EscapeMarkdown(c.unit, true) << ']';
        out << " |";
      }
      out << "\n|";
      for (size_t j = 0; j < t->columns.size(); ++j) out << (j == 0 ? " :--- |" : " ---: |");
      out << '\n';
      for (const auto& row : t->rows) {
        out << '|';
        for (size_t j = 0; j < t->columns.size(); ++j) {
          const Cell empty;
          const Cell& c = j < row.size() ? row[j] : empty;
          const std::string text = EscapeMarkdown(c.text, true);
          switch (c.mark) {
            case Cell::Mark::kQuoted:
              out << " **" << text << "** |";
              break;
            case Cell::Mark::kWarning:
              out << ' ' << text << " (!) |";
              break;
            case Cell::Mark::kError:
              out << ' ' << text << " (!!) |";
              break;
            case Cell::Mark::kNone:
              out << ' ' << text << " |";
              break;
          }
        }
        out << '\n';
      }
      out << '\n';
    } else if (const Plot* p = std::get_if<Plot>(&b)) {
      out << "- plot (in the HTML): *" << EscapeMarkdown(p->title, false) << "* — "
          << EscapeMarkdown(p->y_label, false) << " against " << EscapeMarkdown(p->x_label, false)
          << ", " << p->x.size() << " points; ";
      for (size_t j = 0; j < p->series.size(); ++j) {
        out << (j ? ", " : "") << EscapeMarkdown(p->series[j].name, false);
      }
      if (!p->caption.empty()) out << ". " << EscapeMarkdown(p->caption, false);
      out << "\n\n";
    }
  }
  for (const Section& sub : s.subsections) MarkdownSection(sub, level + 1, out);
}

}  // namespace

std::string RenderHtml(const Document& document, const HtmlOptions& options) {
  if (options.significant_digits < 3 || options.significant_digits > 17) {
    throw std::invalid_argument("report: HtmlOptions::significant_digits must be in [3, 17]");
  }
  const Document d = Prepared(document);
  std::string js_path, css_path;
  DygraphsPaths(options, &js_path, &css_path);
  const std::string js = ReadWhole(js_path, "script");
  const std::string css = ReadWhole(css_path, "style sheet");

  std::ostringstream out;
  out << "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n"
      << "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
      << "<meta name=\"generator\" content=\"mlid\">\n<title>" << EscapeHtml(d.title)
      << "</title>\n<script>" << kErrorTrap << "</script>\n<style>\n"
      << css << "\n</style>\n<style>" << kStyle << "</style>\n<script>\n"
      << js << "\n</script>\n</head>\n<body>\n<h1>" << EscapeHtml(d.title) << "</h1>\n";
  if (!d.lines.empty()) {
    out << "<div class=\"lines\">";
    for (const std::string& l : d.lines) out << "<div>" << EscapeHtml(l) << "</div>";
    out << "</div>\n";
  }
  if (!d.status.empty()) {
    out << "<div class=\"status\">\n";
    for (const Paragraph& p : d.status) HtmlParagraph(p, out);
    out << "</div>\n";
  }
  if (d.sections.size() > 1) {
    out << "<nav><b>Contents</b>\n";
    HtmlToc(d.sections, "s", 0, out);
    out << "</nav>\n";
  }
  std::vector<const Plot*> plots;
  for (size_t i = 0; i < d.sections.size(); ++i) {
    HtmlSection(d.sections[i], 2, "s" + std::to_string(i + 1), out, &plots);
  }
  out << "<pre id=\"mlid-selfcheck\"></pre>\n<script type=\"application/json\" id=\"mlid-data\">"
      << "{\"plots\":[";
  for (size_t i = 0; i < plots.size(); ++i) {
    if (i) out << ",\n";
    PlotJson(*plots[i], options.significant_digits, out);
  }
  out << "]}</script>\n<script>" << kDraw << "</script>\n</body></html>\n";
  return out.str();
}

std::string RenderMarkdown(const Document& document) {
  const Document d = Prepared(document);
  std::ostringstream out;
  out << "# " << EscapeMarkdown(d.title, false) << "\n\n";
  for (const std::string& l : d.lines) out << EscapeMarkdown(l, false) << "  \n";
  if (!d.lines.empty()) out << '\n';
  for (const Paragraph& p : d.status) {
    out << "> " << MarkdownLabel(p.emphasis) << EscapeMarkdown(p.text, false) << "\n\n";
  }
  for (const Section& s : d.sections) MarkdownSection(s, 2, out);
  return out.str();
}

void WriteReport(const Document& document, const std::string& html_path,
                 const HtmlOptions& options) {
  const std::string html = RenderHtml(document, options);
  const std::string md = RenderMarkdown(document);
  const std::string md_path = MarkdownPath(html_path);
  for (const auto& [path, text] : {std::pair<std::string, const std::string*>{html_path, &html},
                                   std::pair<std::string, const std::string*>{md_path, &md}}) {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out << *text;
    out.close();
    if (!out) throw InputError("report: cannot write '" + path + "'");
  }
}

}  // namespace report
}  // namespace mlid
