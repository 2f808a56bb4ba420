// Tube spectra and the tables made from them, shared by every session (an ABC run revisits
// the same kVp): computing one takes xraylib calls, so each is made once. Thread-safe.
#pragma once

#include <memory>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/spectrum.h"
#include "fluoro/sim/state.h"

namespace fluoro::sim {

const MaterialModel& materials();
// Throws std::invalid_argument for a tube whose filtration leaves no spectrum.
std::shared_ptr<const Spectrum> spectrum(const TubeState& t);
// Polychromatic: the spectrum's bins; otherwise one bin at the effective energy.
std::shared_ptr<const SpectralTable> spectral_table(const TubeState& t);

// The render settings of a state without contrast: its method, its tube's beam (the effective
// energy through the HU table, or the spectral channels when polychromatic) and its devices.
RenderSettings beam_settings(const SessionState& s);

}  // namespace fluoro::sim
