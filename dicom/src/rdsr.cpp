// The dose report as DCMTK's dcmsr builds it: an X-Ray Radiation Dose SR document (PS3.3 A.35.8)
// whose content tree is PS3.16 TID 10001, with its included templates written in line (TID 1002
// Observer Context, TID 10002 / 10004 the accumulated dose, TID 10003 an irradiation event with
// its source and mechanical data, 10003b and 10003c). dcmsr checks each relationship against
// the IOD's constraints as the tree is built. docs/PROTOCOL.md, "Dose reports", lists the items.
#include "fluoro/dicom/rdsr.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcmetinf.h>
#include <dcmtk/dcmsr/codes/dcm.h>
#include <dcmtk/dcmsr/dsrdoc.h>

#include "part10.h"

namespace fluoro::dicom {
namespace {

using T = DSRTypes;

// UCUM units (PS3.16's for these concepts).
const DSRBasicCodedEntry kGyM2("Gy.m2", "UCUM", "Gy.m2"), kGy("Gy", "UCUM", "Gy"),
    kSeconds("s", "UCUM", "s"), kDegrees("deg", "UCUM", "deg"), kKv("kV", "UCUM", "kV"),
    kMa("mA", "UCUM", "mA"), kMs("ms", "UCUM", "ms"), kMm("mm", "UCUM", "mm"),
    kPulses("{pulses}", "UCUM", "pulses"), kPulseRate("{pulse}/s", "UCUM", "pulse/s"),
    kFrames("{frames}", "UCUM", "frames");
// CID 10002's fluoroscopy (SNOMED CT; SRT P5-06000 before 2019).
const DSRBasicCodedEntry kFluoroscopy("44491008", "SCT", "Fluoroscopy");

void ok(const OFCondition& c, const char* what) {
  if (c.bad()) throw std::runtime_error(std::string("RDSR: ") + what + ": " + c.text());
}

// A DS value (at most 16 characters) for NUM items.
std::string ds(double v, const char* what) {
  if (!std::isfinite(v))
    throw std::invalid_argument(std::string("RDSR: ") + what + " is not finite");
  char buf[32];
  for (int digits = 10; digits > 0; --digits) {
    std::snprintf(buf, sizeof buf, "%.*g", digits, std::abs(v) < 1e-15 ? 0.0 : v);
    if (std::strlen(buf) <= 16) break;
  }
  return buf;
}

// Builds the tree through one cursor: add() puts an item after the current one, child() below
// it; up() returns to the parent.
class Tree {
 public:
  explicit Tree(DSRDocumentTree& t) : t_(t) {}
  Tree& add(T::E_RelationshipType r, T::E_ValueType v, const DSRCodedEntryValue& name,
            bool below = false) {
    const OFCondition c =
        below ? t_.addChildContentItem(r, v, name) : t_.addContentItem(r, v, name);
    if (c.bad())
      throw std::runtime_error("RDSR: cannot add '" + std::string(name.getCodeMeaning().c_str()) +
                               "': " + c.text());
    name_ = name.getCodeMeaning().c_str();
    return *this;
  }
  Tree& child(T::E_RelationshipType r, T::E_ValueType v, const DSRCodedEntryValue& name) {
    return add(r, v, name, true);
  }
  void up() { t_.goUp(); }
  Tree& code(const DSRCodedEntryValue& value) {
    ok(t_.getCurrentContentItem().setCodeValue(value), name_.c_str());
    return *this;
  }
  Tree& text(const std::string& value) {
    ok(t_.getCurrentContentItem().setStringValue(value.c_str()), name_.c_str());
    return *this;
  }
  Tree& num(double value, const DSRBasicCodedEntry& unit) {
    ok(t_.getCurrentContentItem().setNumericValue(
           DSRNumericMeasurementValue(ds(value, name_.c_str()).c_str(), unit)),
       name_.c_str());
    return *this;
  }
  Tree& template_id(const char* tid) {
    ok(t_.getCurrentContentItem().setTemplateIdentification(tid, "DCMR"), name_.c_str());
    return *this;
  }

 private:
  DSRDocumentTree& t_;
  std::string name_;
};

// A NUM item after the current one.
void number(Tree& t, const DSRCodedEntryValue& name, double v, const DSRBasicCodedEntry& unit,
            bool below = false) {
  t.add(T::RT_contains, T::VT_Num, name, below).num(v, unit);
}

void accumulated(Tree& t, const DoseReport& r) {
  // TID 10002, with TID 10004 in line: the totals, fluoroscopy's and acquisition's.
  t.add(T::RT_contains, T::VT_Container, CODE_DCM_AccumulatedXRayDoseData).template_id("10002");
  t.child(T::RT_hasConceptMod, T::VT_Code, CODE_DCM_AcquisitionPlane).code(CODE_DCM_SinglePlane);
  number(t, CODE_DCM_DoseAreaProductTotal, r.dap_total_gy_m2, kGyM2);
  number(t, CODE_DCM_Dose_RP_Total, r.dose_rp_total_gy, kGy);
  number(t, CODE_DCM_FluoroDoseAreaProductTotal, r.fluoro_dap_gy_m2, kGyM2);
  number(t, CODE_DCM_FluoroDose_RP_Total, r.fluoro_dose_rp_gy, kGy);
  number(t, CODE_DCM_TotalFluoroTime, r.fluoro_time_s, kSeconds);
  number(t, CODE_DCM_AcquisitionDoseAreaProductTotal, r.acquisition_dap_gy_m2, kGyM2);
  number(t, CODE_DCM_AcquisitionDose_RP_Total, r.acquisition_dose_rp_gy, kGy);
  number(t, CODE_DCM_TotalAcquisitionTime, r.acquisition_time_s, kSeconds);
  number(t, CODE_DCM_TotalNumberOfRadiographicFrames, double(r.radiographic_frames), kFrames);
  // The model's reference point is the IRP: 15 cm from the isocentre toward the source.
  t.add(T::RT_contains, T::VT_Code, CODE_DCM_ReferencePointDefinition)
      .code(CODE_DCM_15cmFromIsocenterTowardSource);
  t.up();
}

void event(Tree& t, const DoseEvent& e) {
  t.add(T::RT_contains, T::VT_Container, CODE_DCM_IrradiationEventXRayData).template_id("10003");
  t.child(T::RT_hasConceptMod, T::VT_Code, CODE_DCM_AcquisitionPlane).code(CODE_DCM_SinglePlane);
  t.add(T::RT_contains, T::VT_UIDRef, CODE_DCM_IrradiationEventUID)
      .text(e.uid.empty() ? new_uid() : e.uid);
  t.add(T::RT_contains, T::VT_DateTime, CODE_DCM_DateTimeStarted).text(e.started);
  t.add(T::RT_contains, T::VT_Code, CODE_DCM_IrradiationEventType)
      .code(e.acquisition ? CODE_DCM_StationaryAcquisition_113611 : kFluoroscopy);
  number(t, CODE_DCM_DoseAreaProduct, e.dap_gy_m2, kGyM2);
  number(t, CODE_DCM_Dose_RP, e.dose_rp_gy, kGy);
  // TID 10003c: the C-arm.
  number(t, CODE_DCM_PositionerPrimaryAngle, e.primary_deg, kDegrees);
  number(t, CODE_DCM_PositionerSecondaryAngle, e.secondary_deg, kDegrees);
  number(t, CODE_DCM_PositionerPrimaryEndAngle, e.primary_end_deg, kDegrees);
  number(t, CODE_DCM_PositionerSecondaryEndAngle, e.secondary_end_deg, kDegrees);
  number(t, CODE_DCM_DistanceSourceToDetector, e.sid_mm, kMm);
  number(t, CODE_DCM_DistanceSourceToIsocenter, e.sod_mm, kMm);
  // TID 10003b: the tube, the means over the event's pulses.
  number(t, CODE_DCM_KVP, e.kvp, kKv);
  number(t, CODE_DCM_XRayTubeCurrent, e.ma, kMa);
  number(t, CODE_DCM_PulseWidth, e.pulse_ms, kMs);
  number(t, CODE_DCM_NumberOfPulses, double(e.pulses), kPulses);
  number(t, CODE_DCM_PulseRate, e.pulse_rate_hz, kPulseRate);
  number(t, CODE_DCM_IrradiationDuration, e.duration_s, kSeconds);
  t.up();
}

}  // namespace

std::string write_rdsr(const DoseReport& r) {
  DSRDocument doc(T::DT_XRayRadiationDoseSR);
  // The default repertoire (ASCII): patients' names pass dicom::patient_identity's ASCII check.
  // Every date and time is UTC (DCMTK 3.6.7 refuses a DT's own "+0000").
  ok(doc.setTimezoneOffsetFromUTC("+0000"), "Timezone Offset From UTC");
  const std::string study = r.identity.study_uid.empty() ? new_uid() : r.identity.study_uid;
  ok(doc.createNewSeriesInStudy(study.c_str()), "Study Instance UID");
  ok(doc.setPatientName(r.identity.patient_name.c_str()), "Patient's Name");
  ok(doc.setPatientID(r.identity.patient_id.c_str()), "Patient ID");
  ok(doc.setPatientBirthDate(r.identity.birth_date.c_str()), "Patient's Birth Date");
  ok(doc.setPatientSex(r.identity.sex.c_str()), "Patient's Sex");
  ok(doc.setStudyID("FLUORO"), "Study ID");
  ok(doc.setManufacturer("Fluoro"), "Manufacturer");
  ok(doc.setManufacturerModelName("fluorod (simulated C-arm)"), "Manufacturer's Model Name");
  ok(doc.setDeviceSerialNumber(r.device_name.c_str()), "Device Serial Number");
  ok(doc.setSoftwareVersions(r.software_version.empty() ? "unknown" : r.software_version.c_str()),
     "Software Versions");
  ok(doc.setSeriesDescription("Radiation Dose Report"), "Series Description");
  ok(doc.setSeriesNumber(std::to_string(r.series_number).c_str()), "Series Number");
  ok(doc.setInstanceNumber("1"), "Instance Number");
  if (!r.date.empty()) {
    ok(doc.setContentDate(r.date.c_str()), "Content Date");
    ok(doc.setContentTime(r.time.c_str()), "Content Time");
  }
  // The study began with the first irradiation (the runs' study: the same procedure).
  if (r.started.size() >= 14) {
    ok(doc.setStudyDate(r.started.substr(0, 8).c_str()), "Study Date");
    ok(doc.setStudyTime(r.started.substr(8, 6).c_str()), "Study Time");
  }

  Tree t(doc.getTree());
  t.add(T::RT_isRoot, T::VT_Container, CODE_DCM_XRayRadiationDoseReport).template_id("10001");
  t.child(T::RT_hasConceptMod, T::VT_Code, CODE_DCM_ProcedureReported)
      .code(CODE_DCM_ProjectionXRay);
  // TID 1002 and 1004: the observer is the device, the simulated X-ray system.
  t.add(T::RT_hasObsContext, T::VT_Code, CODE_DCM_ObserverType).code(CODE_DCM_Device);
  t.add(T::RT_hasObsContext, T::VT_UIDRef, CODE_DCM_DeviceObserverUID)
      .text(r.device_uid.empty() ? new_uid() : r.device_uid);
  t.add(T::RT_hasObsContext, T::VT_Text, CODE_DCM_DeviceObserverName).text(r.device_name);
  t.add(T::RT_hasObsContext, T::VT_Text, CODE_DCM_DeviceObserverManufacturer).text("Fluoro");
  t.add(T::RT_hasObsContext, T::VT_Text, CODE_DCM_DeviceObserverModelName)
      .text("fluorod (simulated C-arm)");
  t.add(T::RT_hasObsContext, T::VT_DateTime, CODE_DCM_StartOfXRayIrradiation).text(r.started);
  t.add(T::RT_hasObsContext, T::VT_DateTime, CODE_DCM_EndOfXRayIrradiation).text(r.ended);
  t.add(T::RT_hasObsContext, T::VT_Code, CODE_DCM_ScopeOfAccumulation).code(CODE_DCM_Study);
  t.child(T::RT_hasProperties, T::VT_UIDRef, CODE_DCM_StudyInstanceUID).text(study);
  t.up();
  accumulated(t, r);
  for (const DoseEvent& e : r.events) event(t, e);
  // The numbers are the dose model's, collected as the session ran.
  t.add(T::RT_contains, T::VT_Code, CODE_DCM_SourceOfDoseInformation)
      .code(CODE_DCM_AutomatedDataCollection);

  if (r.complete) ok(doc.completeDocument(), "Completion Flag");
  DcmFileFormat file;
  ok(doc.write(*file.getDataset()), "the document");
  DcmDataset& d = *file.getDataset();
  if (!r.series_uid.empty())
    ok(d.putAndInsertString(DCM_SeriesInstanceUID, r.series_uid.c_str()), "Series Instance UID");
  // The instance was created with its content (DCMTK would say "now"): one instance, one file.
  if (!r.date.empty()) {
    ok(d.putAndInsertString(DCM_InstanceCreationDate, r.date.c_str()), "Instance Creation Date");
    ok(d.putAndInsertString(DCM_InstanceCreationTime, r.time.c_str()), "Instance Creation Time");
  }
  if (!r.sop_uid.empty()) {
    ok(d.putAndInsertString(DCM_SOPInstanceUID, r.sop_uid.c_str()), "SOP Instance UID");
    // The meta header follows the dataset's new instance UID.
    file.getMetaInfo()->findAndDeleteElement(DCM_MediaStorageSOPInstanceUID);
  }
  return part10_bytes(file);
}

}  // namespace fluoro::dicom
