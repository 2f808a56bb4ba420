#include "fluoro/sim/beams.h"

#include <map>
#include <mutex>
#include <tuple>

namespace fluoro::sim {
namespace {

// Polychromatic bins: 35 at 80 kVp. The spectral pass costs little per bin
// (docs/BENCHMARKS.md).
constexpr double kBinKev = 2.0;

// Bounded: cleared when it grows past what a few sessions' ABC runs visit.
class BeamCache {
 public:
  std::shared_ptr<const Spectrum> spectrum(const TubeState& t) {
    std::lock_guard lock(mutex_);
    auto& e = spectra_[{t.kvp, t.al_mm, t.cu_mm}];
    if (!e) e = std::make_shared<Spectrum>(Spectrum::tube({t.kvp, t.al_mm, t.cu_mm, kBinKev}));
    trim();
    return e;
  }
  // The effective energy's mu through the HU table.
  Attenuation attenuation(const TubeState& t) {
    const auto sp = spectrum(t);
    std::lock_guard lock(mutex_);
    auto it = attenuations_.find({t.kvp, t.al_mm, t.cu_mm});
    if (it == attenuations_.end())
      it = attenuations_
               .emplace(std::tuple{t.kvp, t.al_mm, t.cu_mm},
                        Attenuation::materials(materials(), sp->mean_kev()))
               .first;
    return it->second;
  }
  std::shared_ptr<const SpectralTable> table(const TubeState& t) {
    const auto sp = spectrum(t);
    std::lock_guard lock(mutex_);
    auto& e = tables_[{t.kvp, t.al_mm, t.cu_mm, t.polychromatic}];
    if (!e)
      e = std::make_shared<SpectralTable>(t.polychromatic ? SpectralTable(*sp)
                                                          : SpectralTable::effective(*sp));
    return e;
  }

 private:
  void trim() {
    if (spectra_.size() > 512) spectra_.clear();
    if (tables_.size() > 512) tables_.clear();
    if (attenuations_.size() > 512) attenuations_.clear();
  }
  std::mutex mutex_;
  std::map<std::tuple<double, double, double>, std::shared_ptr<const Spectrum>> spectra_;
  std::map<std::tuple<double, double, double, bool>, std::shared_ptr<const SpectralTable>> tables_;
  std::map<std::tuple<double, double, double>, Attenuation> attenuations_;
};
BeamCache& beams() {
  static BeamCache c;
  return c;
}

}  // namespace

const MaterialModel& materials() {
  static const MaterialModel m = MaterialModel::from_ct();
  return m;
}

std::shared_ptr<const Spectrum> spectrum(const TubeState& t) { return beams().spectrum(t); }

std::shared_ptr<const SpectralTable> spectral_table(const TubeState& t) { return beams().table(t); }

RenderSettings beam_settings(const SessionState& s) {
  RenderSettings rs;
  rs.method = s.method;
  if (s.tube.polychromatic)
    rs.beam = Beam{beams().table(s.tube), materials()};
  else
    rs.attenuation = beams().attenuation(s.tube);
  rs.devices.scene = s.device_scene;  // a session's plan adds a filling lumen to it
  return rs;
}

}  // namespace fluoro::sim
