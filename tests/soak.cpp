// fluoro-soak: a long run of ordinary and careless traffic against one fluorod, to see whether
// anything grows. N sessions (default 8), each in a loop: created with a random detector and
// format, streamed with random poses at 30 Hz, injections now and then, format changes,
// reconnects (the WebSocket closed and reattached), then deleted. One more worker uploads a
// small volume, starts a session on it and deletes both. The daemon's RSS and open file
// descriptors are sampled every 2 s; the slopes (least squares over the second half, so the
// warm-up does not count) and every error are reported, with a Markdown table. Memory's slope
// is given three ways: over every sample, over each minute's highest (the ceiling), and per
// level. RSS here is bistable: the process holds a block of about 7 MiB for minutes at a time
// or returns it (docs/BENCHMARKS.md, "The soak again"), so the samples sit on two flat levels, and
// a fit over all of them reads the time spent on each as a slope (+0.5 MiB/min when the upper level
// holds the last quarter). A leak raises every level: the samples are split where their sorted
// values jump by more than 2 MiB, and each level of 30 samples or more over 5 minutes or more is
// fitted alone.
//   fluoro-soak --url URL --pid PID --seconds S [--sessions 8] [--volume FILE.nii]
//               [--samples FILE.csv]   (every sample: t_s, rss_mib, fds)
// Exits 1 when a request failed in a way it should not (a 5xx other than busy, a refused
// session), or a connection could not be made.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/client.h"

using namespace fluoro::protocol;
using nlohmann::json;
using namespace std::chrono_literals;

namespace {

struct Totals {
  std::atomic<long> frames{0}, sessions{0}, reconnects{0}, injections{0}, uploads{0}, bad{0};
  std::mutex mutex;
  std::map<std::string, long> errors;  // error events and refusals, by code
  void error(const std::string& code) {
    std::lock_guard lock(mutex);
    ++errors[code];
  }
};

long proc_value(int pid, const char* key) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) return std::stol(line.substr(std::string(key).size()));
  return -1;
}

int fds(int pid) {
  std::error_code ec;
  int n = 0;
  for (auto it = std::filesystem::directory_iterator("/proc/" + std::to_string(pid) + "/fd", ec);
       !ec && it != std::filesystem::directory_iterator(); ++it)
    ++n;
  return n;
}

// Least-squares slope of y over t (per minute).
double slope(const std::vector<std::pair<double, double>>& v) {
  if (v.size() < 2) return 0;
  double st = 0, sy = 0, stt = 0, sty = 0;
  for (auto [t, y] : v) {
    st += t;
    sy += y;
    stt += t * t;
    sty += t * y;
  }
  const double n = double(v.size()), d = n * stt - st * st;
  return d == 0 ? 0 : (n * sty - st * sy) / d * 60.0;
}

// The slope of each `window` seconds' highest sample, per minute.
double ceiling_slope(const std::vector<std::pair<double, double>>& v, double window) {
  std::vector<std::pair<double, double>> out;
  for (std::size_t i = 0; i < v.size();) {
    const double end = v[i].first + window;
    double t = 0, y = v[i].second;
    std::size_t n = 0;
    for (; i < v.size() && v[i].first < end; ++i, ++n) {
      t += v[i].first;
      y = std::max(y, v[i].second);
    }
    out.push_back({t / double(n), y});
  }
  return slope(out);
}

// Each level's slope (per minute) and mean: the samples split where their sorted values jump
// by more than `gap`; levels of fewer than 30 samples, or spanning less than 5 minutes, left out.
std::vector<std::pair<double, double>> level_slopes(std::vector<std::pair<double, double>> v,
                                                    double gap = 2.0) {
  std::sort(v.begin(), v.end(), [](const auto& a, const auto& b) { return a.second < b.second; });
  std::vector<std::pair<double, double>> out;
  for (std::size_t i = 0; i < v.size();) {
    std::size_t j = i + 1;
    while (j < v.size() && v[j].second - v[j - 1].second <= gap) ++j;
    std::vector<std::pair<double, double>> level(v.begin() + long(i), v.begin() + long(j));
    std::sort(level.begin(), level.end());
    double mean = 0;
    for (const auto& p : level) mean += p.second / double(level.size());
    if (level.size() >= 30 && level.back().first - level.front().first >= 300)
      out.push_back({slope(level), mean});
    i = j;
  }
  return out;
}

void session_worker(const std::string& url, int seed, double until, Totals& tot) {
  std::mt19937 rng(seed);
  auto uni = [&](double a, double b) { return std::uniform_real_distribution<double>(a, b)(rng); };
  const PixelFormat formats[] = {PixelFormat::jpeg, PixelFormat::png16, PixelFormat::raw16,
                                 PixelFormat::float32};
  while (steady_seconds() < until) {
    SessionSpec spec;
    spec.detector.cols = spec.detector.rows = int(uni(0, 1) < 0.5 ? 64 : 128);
    spec.fps = uni(0, 1) < 0.5 ? 15 : 30;
    spec.format = formats[rng() % 4];
    spec.stream = StreamMode::continuous;
    SessionClient::Handlers h;
    h.on_frame = [&](const ReceivedFrame&) { tot.frames++; };
    h.on_event = [&](const Event& e) {
      if (e.type == "error")
        tot.error((e.code.empty() ? "error" : e.code) + (e.field.empty() ? "" : "/" + e.field));
    };
    std::unique_ptr<SessionClient> c;
    try {
      c = std::make_unique<SessionClient>(url, spec, h,
                                          SessionClient::Options{false, 15, token_from_env()});
    } catch (const ClientError& e) {
      tot.error("create " + std::to_string(e.status()) + " " + e.code());
      if (e.status() != 503) tot.bad++;
      std::this_thread::sleep_for(500ms);
      continue;
    } catch (const std::exception& e) {
      tot.error("unreachable");
      tot.bad++;
      std::this_thread::sleep_for(500ms);
      continue;
    }
    tot.sessions++;
    const std::string id = c->session_id();
    const double life = steady_seconds() + uni(4, 12);
    while (steady_seconds() < std::min(life, until)) {
      for (int k = 0; k < 30 && steady_seconds() < life; ++k) {
        Pose p;
        p.primary_deg = uni(-90, 90);
        p.secondary_deg = uni(-30, 30);
        c->send(p);
        std::this_thread::sleep_for(33ms);
      }
      const double r = uni(0, 1);
      if (r < 0.3) {
        Injection in;
        in.label = 3;
        in.rate_ml_s = uni(1, 6);
        in.duration_s = uni(0.5, 2);
        c->send(in);
        tot.injections++;
      } else if (r < 0.5) {
        c->send(Format{formats[rng() % 4]});
      } else if (r < 0.65) {  // a reconnect: the socket goes, the session stays and is reattached
        c.reset();
        c = std::make_unique<SessionClient>(url, id, h, token_from_env());
        tot.reconnects++;
      }
    }
    try {
      c->remove();
    } catch (const std::exception&) {
      tot.error("delete");
      tot.bad++;
    }
  }
}

void volume_worker(const std::string& url, const std::string& file, double until, Totals& tot) {
  std::ifstream in(file, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string token = token_from_env();
  while (steady_seconds() < until) {
    const auto r = http_request(url, "POST", "/v1/volumes/upload?filename=soak.nii", bytes,
                                "application/octet-stream", 30, token);
    if (r.status != 201) {
      tot.error("upload " + std::to_string(r.status));
      if (r.status != 503) tot.bad++;
      std::this_thread::sleep_for(1s);
      continue;
    }
    tot.uploads++;
    const std::string vid = json::parse(r.body)["id"];
    const auto s = http_request(
        url, "POST", "/v1/sessions",
        json{{"volume", vid}, {"fps", 10}, {"detector", {{"cols", 64}, {"rows", 64}}}}.dump(),
        "application/json", 30, token);
    if (s.status == 201) {
      std::this_thread::sleep_for(2s);
      http_request(url, "DELETE", "/v1/sessions/" + json::parse(s.body)["id"].get<std::string>(),
                   "", "application/json", 30, token);
    }
    const auto d =
        http_request(url, "DELETE", "/v1/volumes/" + vid, "", "application/json", 30, token);
    if (d.status != 204) {
      tot.error("delete volume " + std::to_string(d.status));
      tot.bad++;
    }
    std::this_thread::sleep_for(1s);
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::string url = "http://127.0.0.1:8080", volume, samples;
  int pid = 0, sessions = 8;
  double seconds = 120;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    if (a == "--url")
      url = v;
    else if (a == "--pid")
      pid = std::stoi(v);
    else if (a == "--seconds")
      seconds = std::stod(v);
    else if (a == "--sessions")
      sessions = std::stoi(v);
    else if (a == "--volume")
      volume = v;
    else if (a == "--samples")
      samples = v;
    else {
      std::cerr << "usage: fluoro-soak --url URL --pid PID --seconds S [--sessions N] [--volume "
                   "FILE.nii] [--samples FILE.csv]\n";
      return 2;
    }
  }
  if (pid <= 0) {
    std::cerr << "fluoro-soak: --pid (fluorod's) is needed to sample its memory and descriptors\n";
    return 2;
  }
  Totals tot;
  const double t0 = steady_seconds(), until = t0 + seconds;
  std::vector<std::thread> workers;
  for (int k = 0; k < sessions; ++k)
    workers.emplace_back(session_worker, url, 1000 + k, until, std::ref(tot));
  if (!volume.empty()) workers.emplace_back(volume_worker, url, volume, until, std::ref(tot));
  std::vector<std::pair<double, double>> rss, fd;
  std::printf(
      "| t (s) | RSS (MiB) | fds | frames | sessions |\n| ---: | ---: | ---: | ---: | ---: |\n");
  std::ofstream csv;
  if (!samples.empty()) csv.open(samples), csv << "t_s,rss_mib,fds\n";
  const double every = std::max(2.0, seconds / 20);  // a row of the table
  double row = t0 + every;
  for (double next = t0 + 2; steady_seconds() < until; next += 2) {
    std::this_thread::sleep_for(
        std::chrono::duration<double>(std::max(0.0, next - steady_seconds())));
    const double t = steady_seconds() - t0;
    const long r = proc_value(pid, "VmRSS:");
    const int f = fds(pid);
    if (r < 0) {
      std::printf("fluorod (pid %d) is gone\n", pid);
      for (auto& w : workers) w.detach();
      return 1;
    }
    if (csv) csv << t << "," << r / 1024.0 << "," << f << std::endl;
    if (t >= seconds / 2) {
      rss.push_back({t, r / 1024.0});
      fd.push_back({t, double(f)});
    }
    if (steady_seconds() < row) continue;
    row += every;
    std::printf("| %.0f | %.1f | %d | %ld | %ld |\n", t, r / 1024.0, f, tot.frames.load(),
                tot.sessions.load());
    std::fflush(stdout);
  }
  for (auto& w : workers) w.join();
  std::this_thread::sleep_for(2s);  // sockets closing
  std::printf(
      "\nafter %.0f s with %d session workers%s: %ld frames delivered, %ld sessions, %ld "
      "reconnects, "
      "%ld injections, %ld uploads; over the second half, RSS slope %+.3f MiB/min (%zu samples), "
      "its ceiling's %+.3f (each minute's highest), fd slope %+.2f /min; fds at the end %d\n",
      seconds, sessions, volume.empty() ? "" : " and a volume worker", tot.frames.load(),
      tot.sessions.load(), tot.reconnects.load(), tot.injections.load(), tot.uploads.load(),
      slope(rss), rss.size(), ceiling_slope(rss, 60), slope(fd), fds(pid));
  const auto levels = level_slopes(rss);
  std::printf("RSS per level:%s", levels.empty() ? " none of 30 samples over 5 minutes" : "");
  for (const auto& [per_min, mean] : levels)
    std::printf(" %+.3f MiB/min at %.1f MiB;", per_min, mean);
  std::printf("\n");
  std::printf("errors:");
  {
    std::lock_guard lock(tot.mutex);
    if (tot.errors.empty()) std::printf(" none");
    for (const auto& [k, n] : tot.errors) std::printf(" %s x%ld;", k.c_str(), n);
  }
  std::printf("\nunexpected failures: %ld\n", tot.bad.load());
  return tot.bad ? 1 : 0;
}
