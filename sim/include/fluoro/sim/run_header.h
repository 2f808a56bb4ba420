// What a recorded run says of its frames beyond their pixels (DICOM XA, dicom/run.h): the
// header a state gives its run, and whose patient it is.
#pragma once

#include <optional>
#include <string>

#include "fluoro/dicom/run.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/volume.h"
#include "fluoro/sim/state.h"

namespace fluoro::sim {

// A run's description from the state and projection of its first frame, with its window on p:
// the matrix, the geometry, the collimator, the tube (what fluorod's runs and `fluoro render
// --sweep --out run.dcm` share). Series, UIDs, times, dose and frames are the caller's.
dicom::Run run_header(const SessionState& s, const Projection& p, double window_lo,
                      double window_hi);

// The identity recorded runs of a volume carry: its patient's (tags from a DICOM CT) when
// `allowed` (fluorod --runs-identity patient) and they pass dicom::patient_identity; nullopt
// (the anonymous training patient) otherwise, `refused` (when given) getting the reason.
std::optional<dicom::Identity> run_identity(const PatientTags& tags, bool allowed,
                                            std::string* refused = nullptr);

}  // namespace fluoro::sim
