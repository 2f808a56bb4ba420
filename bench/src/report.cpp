// The benchmark's outputs: the console table, CSV, JSON, the speed-against-error plot and the
// generated section of docs/BENCHMARKS.md.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <nlohmann/json.hpp>

#include "bench_internal.h"

namespace fluoro::bench {
namespace {

std::string num(double v, const char* fmt) {
  if (!std::isfinite(v)) return "-";
  char b[32];
  std::snprintf(b, sizeof b, fmt, v);
  return b;
}

struct Column {
  const char* title;
  std::string (*get)(const Row&);
};

const std::vector<Column>& columns() {
  static const std::vector<Column> c = {
      {"volume", [](const Row& r) { return r.volume; }},
      {"detector", [](const Row& r) { return r.detector; }},
      {"method", [](const Row& r) { return r.method; }},
      {"ms median", [](const Row& r) { return num(r.ms_median, "%.1f"); }},
      {"ms min", [](const Row& r) { return num(r.ms_min, "%.1f"); }},
      {"Msamples/s", [](const Row& r) { return num(r.msamples_per_s, "%.0f"); }},
      {"err mean", [](const Row& r) { return num(r.err_mean, "%.1e"); }},
      {"err p99", [](const Row& r) { return num(r.err_p99, "%.1e"); }},
      {"err max", [](const Row& r) { return num(r.err_max, "%.1e"); }},
      {"vs siddon", [](const Row& r) { return num(r.err_siddon, "%.1e"); }},
      {"vs analytic", [](const Row& r) { return num(r.err_analytic, "%.1e"); }},
      {"GPU MB", [](const Row& r) { return num(r.gpu_mb, "%.1f"); }},
      {"upload ms", [](const Row& r) { return num(r.upload_ms, "%.0f"); }},
      {"x peer", [](const Row& r) { return num(r.peer_speedup, "%.2f"); }},
  };
  return c;
}

// Rows of one (volume, detector) group that no faster row beats on error.
std::vector<const Row*> pareto(const std::vector<const Row*>& group) {
  std::vector<const Row*> sorted;
  for (const Row* r : group)
    if (std::isfinite(r->ms_median) && std::isfinite(r->err_mean)) sorted.push_back(r);
  std::sort(sorted.begin(), sorted.end(),
            [](const Row* a, const Row* b) { return a->ms_median < b->ms_median; });
  std::vector<const Row*> front;
  double best = INFINITY;
  for (const Row* r : sorted)
    if (r->err_mean < best) {
      front.push_back(r);
      best = r->err_mean;
    }
  return front;
}

std::vector<std::pair<std::string, std::vector<const Row*>>> groups(const std::vector<Row>& rows) {
  std::vector<std::pair<std::string, std::vector<const Row*>>> g;
  for (const Row& r : rows) {
    const std::string key = r.volume + " @ " + r.detector;
    if (g.empty() || g.back().first != key) g.push_back({key, {}});
    g.back().second.push_back(&r);
  }
  return g;
}

std::string markdown_table(const std::vector<Row>& rows) {
  std::ostringstream s;
  s << "|";
  for (const auto& c : columns()) s << " " << c.title << " |";
  s << "\n|";
  for (std::size_t k = 0; k < columns().size(); ++k) s << " --- |";
  s << "\n";
  for (const Row& r : rows) {
    s << "|";
    for (const auto& c : columns()) s << " " << c.get(r) << " |";
    s << "\n";
  }
  return s.str();
}

}  // namespace

void print_table(const std::vector<Row>& rows, const Machine& m) {
  std::vector<std::size_t> w;
  for (const auto& c : columns()) {
    std::size_t n = std::string(c.title).size();
    for (const Row& r : rows) n = std::max(n, c.get(r).size());
    w.push_back(n);
  }
  std::printf("\n%s, %d cores, GL_RENDERER %s, %s\n", m.cpu.c_str(), m.cores, m.gl_renderer.c_str(),
              m.date.c_str());
  for (std::size_t k = 0; k < w.size(); ++k) std::printf("%-*s  ", int(w[k]), columns()[k].title);
  std::printf("\n");
  for (const Row& r : rows) {
    for (std::size_t k = 0; k < w.size(); ++k)
      std::printf("%-*s  ", int(w[k]), columns()[k].get(r).c_str());
    if (!r.note.empty()) std::printf("(%s)", r.note.c_str());
    std::printf("\n");
  }
}

void write_csv(const std::string& path, const std::vector<Row>& rows) {
  std::ofstream f(path);
  f << "volume,detector,method,setting,ms_median,ms_min,msamples_per_s,err_mean,err_p99,err_max,"
       "err_vs_siddon,err_vs_analytic,gpu_mb,upload_ms,host_mb,peer_speedup,note\n";
  auto v = [](double x) { return std::isfinite(x) ? std::to_string(x) : std::string(); };
  for (const Row& r : rows)
    f << r.volume << "," << r.detector << "," << r.method << ",\"" << r.setting << "\","
      << v(r.ms_median) << "," << v(r.ms_min) << "," << v(r.msamples_per_s) << "," << v(r.err_mean)
      << "," << v(r.err_p99) << "," << v(r.err_max) << "," << v(r.err_siddon) << ","
      << v(r.err_analytic) << "," << v(r.gpu_mb) << "," << v(r.upload_ms) << "," << v(r.host_mb)
      << "," << v(r.peer_speedup) << ",\"" << r.note << "\"\n";
}

void write_json(const std::string& path, const std::vector<Row>& rows, const Machine& m) {
  auto v = [](double x) { return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr); };
  nlohmann::json a = nlohmann::json::array();
  for (const Row& r : rows)
    a.push_back({{"volume", r.volume},
                 {"detector", r.detector},
                 {"method", r.method},
                 {"setting", r.setting},
                 {"ms_median", v(r.ms_median)},
                 {"ms_min", v(r.ms_min)},
                 {"msamples_per_s", v(r.msamples_per_s)},
                 {"err_mean", v(r.err_mean)},
                 {"err_p99", v(r.err_p99)},
                 {"err_max", v(r.err_max)},
                 {"err_vs_siddon", v(r.err_siddon)},
                 {"err_vs_analytic", v(r.err_analytic)},
                 {"gpu_mb", v(r.gpu_mb)},
                 {"upload_ms", v(r.upload_ms)},
                 {"host_mb", v(r.host_mb)},
                 {"peer_speedup", v(r.peer_speedup)},
                 {"note", r.note},
                 {"cpu", m.cpu},
                 {"gl_renderer", m.gl_renderer},
                 {"date", m.date}});
  std::ofstream(path) << a.dump(2) << "\n";
}

std::string write_plot(const std::string& path, const std::vector<Row>& rows) {
  if (std::system("command -v gnuplot > /dev/null 2>&1") != 0)
    return "gnuplot not installed (Debian gnuplot-nox)";
  const auto g = groups(rows);
  if (g.empty()) return "no rows";
  const std::string dat = path + ".dat", script = path + ".gp";
  std::ofstream d(dat);
  for (const auto& [key, group] : g) {
    for (const Row* r : group)
      if (std::isfinite(r->ms_median) && std::isfinite(r->err_mean) && r->err_mean > 0)
        d << r->ms_median << " " << r->err_mean << " " << r->method << "\n";
    d << "\n\n";
    for (const Row* r : pareto(group))
      if (r->err_mean > 0) d << r->ms_median << " " << r->err_mean << "\n";
    d << "\n\n";
  }
  d.close();
  const int n = int(g.size()), cols = n > 3 ? 3 : n, rws = (n + cols - 1) / cols;
  std::ofstream s(script);
  s << "set terminal pngcairo size " << 520 * cols << "," << 440 * rws << " font 'sans,9'\n"
    << "set output '" << path << "'\nset logscale xy\nset grid\n"
    << "set format y '%.0e'\nset xlabel 'ms per frame (median)'\nset ylabel 'mean relative error "
       "vs trilinear truth'\n"
    << "set multiplot layout " << rws << "," << cols << "\n";
  for (int k = 0; k < n; ++k)
    s << "set title '" << g[k].first << "'\n"
      << "plot '" << dat << "' index " << 2 * k
      << " using 1:2 with points pt 7 ps 1 lc rgb '#3060a0' notitle, "
      << "'' index " << 2 * k
      << " using 1:2:3 with labels offset 0.6,0.5 left font 'sans,7' notitle, "
      << "'' index " << 2 * k + 1
      << " using 1:2 with linespoints lw 2 pt 6 ps 1.6 lc rgb '#c03020' title 'Pareto front'\n";
  s << "unset multiplot\n";
  s.close();
  const std::string cmd = "gnuplot '" + script + "' 2> '" + path + ".log'";
  if (std::system(cmd.c_str()) != 0) return "gnuplot failed; see " + path + ".log";
  std::filesystem::remove(dat);
  std::filesystem::remove(script);
  std::filesystem::remove(path + ".log");
  return "";
}

void update_doc(const std::string& path, const std::vector<Row>& rows, const Machine& m,
                const std::string& plot_path) {
  std::ostringstream s;
  s << "<!-- bench:begin (generated by `fluoro bench`; edit outside these markers) -->\n";
  s << "Machine: " << m.cpu << ", " << m.cores << " cores; GL_RENDERER `" << m.gl_renderer << "`; "
    << m.date << ". Truth: the double-precision trilinear integral of the same volume and pose; "
    << "errors are relative, over rays with p >= 0.05. \"x peer\": plastimatch's time over this "
       "row's, where this row's mean error is no larger than plastimatch's.\n\n";
  s << markdown_table(rows) << "\n";
  if (!plot_path.empty()) {
    const auto rel =
        std::filesystem::relative(plot_path, std::filesystem::path(path).parent_path());
    s << "![speed against error](" << rel.string() << ")\n\n";
  }
  // The founding paper's Table 1 beside seed and the fastest row within 1e-3 mean error.
  s << "Founding paper, Table 1 (1280x960, 2003 NVIDIA hardware) beside Fluoro on this machine:\n\n"
    << "| volume | paper fps | seed fps | fastest row with mean error <= 1e-3 | its fps |\n"
    << "| --- | --- | --- | --- | --- |\n";
  const std::map<std::string, double> paper = {
      {"phantom-256x256x106", 30.2}, {"phantom-256", 20.2}, {"phantom-512", 4.5}};
  for (const auto& [vol, fps] : paper) {
    const Row* seed = nullptr;
    const Row* best = nullptr;
    for (const Row& r : rows) {
      if (r.volume != vol || r.detector != "1280x960" || !std::isfinite(r.ms_median)) continue;
      if (r.method == "seed") seed = &r;
      if (r.err_mean <= 1e-3 && (!best || r.ms_median < best->ms_median)) best = &r;
    }
    if (!seed && !best) continue;
    s << "| " << vol << " | " << fps << " | "
      << (seed ? num(1000.0 / seed->ms_median, "%.2f") : "-") << " | "
      << (best ? best->method : "-") << " | "
      << (best ? num(1000.0 / best->ms_median, "%.2f") : "-") << " |\n";
  }
  s << "<!-- bench:end -->";
  replace_section(path, "bench", s.str());
}

void replace_section(const std::string& path, const std::string& tag, const std::string& text) {
  std::string doc;
  {
    std::ifstream in(path);
    std::stringstream b;
    b << in.rdbuf();
    doc = b.str();
  }
  const std::string end_marker = "<!-- " + tag + ":end -->";
  const auto a = doc.find("<!-- " + tag + ":begin"), e = doc.find(end_marker);
  std::ofstream out(path);
  if (a != std::string::npos && e != std::string::npos && e > a)
    out << doc.substr(0, a) << text << doc.substr(e + end_marker.size());
  else
    out << doc << "\n" << text << "\n";
}

}  // namespace fluoro::bench
