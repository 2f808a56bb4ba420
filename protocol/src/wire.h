// What the protocol's own files share (private to protocol/src): the readers and writers of the
// settings groups (settings.cpp), of devices (devices.cpp), used by the control messages
// (messages.cpp) and the session spec alike.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"

namespace fluoro::protocol::wire {

using nlohmann::json;

// ---- messages.cpp ----
ProtocolError too_large(std::size_t size, std::size_t limit, const char* which);
// Texts up to the larger devices limit are parsed; the caller refuses one over its own type's
// limit once the type is known (which may come last in the object).
json parse_object(const std::string& text, const char* what);

// ---- settings.cpp: one group of settings, read whole (unknown fields refused) or written ----
Pose read_pose(const json& j);
DetectorSetting read_detector(const json& j);
BeamSetting read_beam(const json& j);
Effects read_effects(const json& j);
MotionSetting read_motion(const json& j);
// The fields that are set (all of them, the unset ones as null, when `nulls`).
void write_pose(json& j, const Pose& p, bool nulls = false);
void write_detector(json& j, const DetectorSetting& d, bool nulls = false);
void write_beam(json& j, const BeamSetting& b, bool nulls = false);
void write_effects(json& j, const Effects& e, bool nulls = false);
void write_motion(json& j, const MotionSetting& m, bool nulls = false);
Subtraction subtraction_from(const char* key, const std::string& name);

// ---- devices.cpp ----
// "field[k]"
std::string at(const std::string& field, std::size_t k);
void check_device_id(const std::string& id, const std::string& field);
// j[key]: the whole set, each device read and checked, ids unique.
std::vector<Device> devices_field(const json& j, const char* key);
json devices_json(const std::vector<Device>& devices);
DevicePoints device_points_fields(const json& j);

}  // namespace fluoro::protocol::wire
