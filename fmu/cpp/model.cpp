// The robot behind the FMU (see model.hpp). Equations: Yildiz (2014), chapter 3, via
// plant/cpp/soa.cpp; RK4 as in any numerical-analysis text.
#include "model.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace soafmu {

const GroupInfo kGroups[kNumGroups] = {
#define SOA_INFO(id, field, pj, w, cap, c, v, name, labels, integer) \
  {id, #field, pj != 0, w, cap, c, v, name, labels, integer != 0},
    SOA_GROUPS(SOA_INFO)
#undef SOA_INFO
};

const ViewInfo kViews[] = {
#define SOA_VIEW_INFO(g, offset, width, name) {g, offset, width, name},
    SOA_VIEWS(SOA_VIEW_INFO)
#undef SOA_VIEW_INFO
};

namespace {

using Vec = Eigen::Map<const soa::VecX>;
using MVec = Eigen::Map<soa::VecX>;

double* group_ptr(State& s, int g) {
  switch (g) {
#define SOA_PTR(id, field, pj, w, cap, c, v, name, labels, integer) \
  case id:                                                 \
    return s.field;
    SOA_GROUPS(SOA_PTR)
#undef SOA_PTR
  }
  return nullptr;
}

int group_size(int g, int n) { return kGroups[g].per_joint ? kGroups[g].width * n : kGroups[g].width; }

uint64_t fnv1a(const unsigned char* p, size_t size) {
  uint64_t h = 1469598103934665603ull;
  for (size_t i = 0; i < size; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

uint64_t fnv1a(const std::string& text) {
  return fnv1a(reinterpret_cast<const unsigned char*>(text.data()), text.size());
}

bool is_limit_group(int g) {
  return g == kG_q_min || g == kG_q_max || g == kG_qd_max || g == kG_tau_max;
}

// Value of attribute `name` in the start tag `tag` (between '<' and '>'), "" if absent.
std::string xml_attr(const std::string& tag, const std::string& name) {
  size_t pos = 0;
  while ((pos = tag.find(name, pos)) != std::string::npos) {
    const bool starts = pos > 0 && std::isspace(static_cast<unsigned char>(tag[pos - 1]));
    size_t eq = pos + name.size();
    while (eq < tag.size() && std::isspace(static_cast<unsigned char>(tag[eq]))) ++eq;
    if (starts && eq < tag.size() && tag[eq] == '=') {
      size_t q = eq + 1;
      while (q < tag.size() && std::isspace(static_cast<unsigned char>(tag[q]))) ++q;
      if (q < tag.size() && (tag[q] == '"' || tag[q] == '\'')) {
        const size_t end = tag.find(tag[q], q + 1);
        if (end != std::string::npos) return tag.substr(q + 1, end - q - 1);
      }
    }
    pos += name.size();
  }
  return std::string();
}

// One parameter's start as modelDescription.xml declares it: attribute texts, unparsed.
struct XmlStart {
  std::string name, value_reference, type, start;  // type: the element, "Real", "Float64", ...
};

// The element name of the tag at xml[at] ("<Real start=..." -> "Real").
std::string element_name(const std::string& xml, size_t at) {
  const size_t end = xml.find_first_of(" \t\r\n/>", at + 1);
  return xml.substr(at + 1, end == std::string::npos ? std::string::npos : end - at - 1);
}

// Every parameter of the description `xml` that declares a start, in the layout of
// `version` (FMI 3.0: Float64s first, then Int32s, then Enumerations).
std::vector<XmlStart> parameter_starts(const std::string& xml, FmiVersion version) {
  // Plain arrays: a static with a destructor would run at exit, after an importer has
  // unloaded this library.
  static const char* const kTags[2][3] = {{"<ScalarVariable"},
                                          {"<Float64 ", "<Int32 ", "<Enumeration "}};
  const bool fmi2 = version == FmiVersion::k2;
  std::vector<XmlStart> out;
  for (const char* element : kTags[fmi2 ? 0 : 1]) {
    if (!element) break;
    size_t pos = 0;
    while ((pos = xml.find(element, pos)) != std::string::npos) {
      const size_t tag_end = xml.find('>', pos);
      if (tag_end == std::string::npos) break;
      const std::string tag = xml.substr(pos, tag_end - pos);
      const size_t at = pos;
      pos = tag_end;
      if (xml_attr(tag, "causality") != "parameter") continue;
      XmlStart p{xml_attr(tag, "name"), xml_attr(tag, "valueReference"), element_name(xml, at),
                 xml_attr(tag, "start")};
      if (fmi2) {  // the type element holds the start: <Real .../> before </ScalarVariable>
        const size_t body_end = std::min(xml.find("</ScalarVariable>", tag_end), xml.size());
        const size_t t = xml.find('<', tag_end);
        if (tag.back() == '/' || t == std::string::npos || t >= body_end) continue;
        p.type = element_name(xml, t);
        p.start = xml_attr(xml.substr(t, xml.find('>', t) - t), "start");
        if (p.type != "Real" && p.type != "Integer") continue;
      }
      if (!p.start.empty()) out.push_back(p);
    }
  }
  return out;
}

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// Mass and inertia about the CoM physically consistent (as plant.robot.check_inertia).
bool check_inertia(double m, const double* I6, std::string& why) {
  soa::Mat3 I;
  I << I6[0], I6[1], I6[2], I6[1], I6[3], I6[4], I6[2], I6[4], I6[5];
  if (m == 0.0) {
    if (I.cwiseAbs().maxCoeff() > 0.0) {
      why = "a massless body must have zero inertia";
      return false;
    }
    return true;
  }
  Eigen::SelfAdjointEigenSolver<soa::Mat3> es(I, Eigen::EigenvaluesOnly);
  const soa::Vec3 ev = es.eigenvalues();  // ascending
  // Positive semi-definite: a point mass (zero inertia about its CoM) is physical; a
  // singular mass matrix it may cause is reported by the dynamics (singular_cause).
  // Tolerances as plant/inertia.py.
  const double tol = 1e-9 * std::max(ev[2], 0.0) + 1e-18;
  if (!(ev[0] >= -tol)) {
    why = "inertia is not positive semi-definite (principal moments " + fmt(ev[0]) + ", " +
          fmt(ev[1]) + ", " + fmt(ev[2]) + ")";
    return false;
  }
  if (ev[0] + ev[1] < ev[2] - tol) {
    why = "inertia violates the triangle inequality (principal moments " + fmt(ev[0]) + ", " +
          fmt(ev[1]) + ", " + fmt(ev[2]) + ")";
    return false;
  }
  return true;
}

soa::Mat3 mat3(const double* r) {
  soa::Mat3 R;
  R << r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8];
  return R;
}

soa::Mat3 sym3(const double* I6) {
  soa::Mat3 I;
  I << I6[0], I6[1], I6[2], I6[1], I6[3], I6[4], I6[2], I6[4], I6[5];
  return I;
}

inline double sgn(double x) { return (x > 0.0) - (x < 0.0); }

}  // namespace

std::string path_from_uri(const std::string& uri, bool windows) {
  std::string p = uri;
  const bool is_uri = p.rfind("file:", 0) == 0;
  if (is_uri) {
    p = p.substr(5);
    if (p.rfind("////", 0) == 0) {  // file:////server/share (UNC, the old form)
      p = p.substr(2);
    } else if (p.rfind("///", 0) == 0) {  // file:///path, file:///C:/path
      p = p.substr(2);
    } else if (p.rfind("//", 0) == 0) {  // file://host/path
      const size_t slash = p.find('/', 2);
      const std::string host = p.substr(2, slash == std::string::npos ? std::string::npos
                                                                       : slash - 2);
      const std::string rest = slash == std::string::npos ? std::string() : p.substr(slash);
      if (host.empty() || host == "localhost" || !windows) {
        p = rest;
      } else {
        p = "//" + host + rest;  // UNC: \\server\share\...
      }
    }
  }
  std::string out;
  for (size_t i = 0; i < p.size(); ++i) {
    if (is_uri && p[i] == '%' && i + 2 < p.size() &&
        std::isxdigit(static_cast<unsigned char>(p[i + 1])) &&
        std::isxdigit(static_cast<unsigned char>(p[i + 2]))) {
      out += static_cast<char>(std::strtol(p.substr(i + 1, 2).c_str(), nullptr, 16));
      i += 2;
    } else {
      out += p[i];
    }
  }
  // /C:/path -> C:/path on Windows.
  if (windows && out.size() >= 3 && out[0] == '/' &&
      std::isalpha(static_cast<unsigned char>(out[1])) && out[2] == ':')
    out = out.substr(1);
  if (windows)
    for (char& c : out)
      if (c == '\\') c = '/';
  while (out.size() > 1 && out.back() == '/') out.pop_back();
  return out;
}

void serialize_state(const State& s, unsigned char* out) {
  State copy = s;
  copy.checksum = fnv1a(reinterpret_cast<const unsigned char*>(&copy), offsetof(State, checksum));
  std::memcpy(out, &copy, sizeof(State));
}

bool deserialize_state(const unsigned char* in, size_t size, uint64_t guid_hash, int n,
                       State& out, std::string& why) {
  if (size != sizeof(State)) {
    why = "serialized state has " + std::to_string(size) + " bytes, expected " +
          std::to_string(sizeof(State));
    return false;
  }
  State tmp;
  std::memcpy(&tmp, in, sizeof(State));
  if (tmp.checksum != fnv1a(in, offsetof(State, checksum))) {
    why = "the serialized state is corrupted (checksum mismatch)";
    return false;
  }
  if (tmp.magic != kStateMagic || tmp.guid_hash != guid_hash || tmp.n != n) {
    why = "the serialized state belongs to another FMU (GUID or dof differs)";
    return false;
  }
  out = tmp;
  return true;
}

// ------------------------------------------------------------------ resources
Robot::Robot(const std::string& resource_location, const std::string& guid,
             bool windows_paths, FmiVersion fmi, DecodeVariable numbering) {
  auto d = std::make_shared<Description>();
  const std::string resource_dir = path_from_uri(resource_location, windows_paths);
  const std::string path = resource_dir + "/robot.txt";
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open the resource file " + path);
  std::stringstream buf;
  buf << in.rdbuf();
  const std::string text = buf.str();
  std::istringstream tok(text);
  std::string key, word;
  auto numbers = [&](const char* what, double* out, int count) {
    if (!(tok >> key) || key != what)
      throw std::runtime_error(path + ": expected '" + what + "', found '" + key + "'");
    for (int i = 0; i < count; ++i) {
      if (!(tok >> word)) throw std::runtime_error(path + ": '" + what + "' is short");
      char* end = nullptr;
      out[i] = std::strtod(word.c_str(), &end);
      if (end == word.c_str() || *end != '\0')
        throw std::runtime_error(path + ": '" + what + "': bad number '" + word + "'");
    }
  };
  int version = 0;
  if (!(tok >> key >> version) || key != "soacosim-fmu" || version != 2)
    throw std::runtime_error(path + ": not a soacosim FMU resource file (version 2)");
  if (!(tok >> key >> d->guid) || key != "guid")
    throw std::runtime_error(path + ": no guid line");
  if (d->guid != guid)
    throw std::runtime_error("wrong GUID: the instance was asked for " + guid +
                             " but the FMU resources are " + d->guid);
  double nd = 0;
  numbers("dof", &nd, 1);
  if (!(nd >= 1 && nd <= kMaxDof) || nd != std::floor(nd))
    throw std::runtime_error(path + ": dof must be an integer in 1.." + std::to_string(kMaxDof));
  const int n = d->n = static_cast<int>(nd);
  numbers("type", d->type, n);
  numbers("R_joint", d->R_joint, 9 * n);
  numbers("p_joint", d->p_joint, 3 * n);
  numbers("axis", d->axis, 3 * n);
  numbers("R_tip", d->R_tip, 9);
  numbers("p_tip", d->p_tip, 3);
  std::memset(&d->defaults, 0, sizeof(State));
  for (int g = 0; g < kNumGroups; ++g)
    if (kGroups[g].causality == kParameter)
      numbers(kGroups[g].field, group_ptr(d->defaults, g), group_size(g, n));
  if (!(tok >> key) || key != "end") throw std::runtime_error(path + ": missing 'end'");
  d->guid_hash = fnv1a(d->guid);
  d->defaults.magic = kStateMagic;
  d->defaults.guid_hash = d->guid_hash;
  d->defaults.n = n;
  d->defaults.params_dirty = 1;
  desc_ = d;
  std::string why;
  if (!check_state(d->defaults, why)) throw std::runtime_error(path + ": " + why);

  // Parameter start values from modelDescription.xml (beside resources/): a start a tool
  // edited there wins over robot.txt's copy.
  const size_t slash = resource_dir.find_last_of('/');
  const std::string xml_path =
      (slash == std::string::npos ? std::string(".") : resource_dir.substr(0, slash)) +
      "/modelDescription.xml";
  s = d->defaults;
  if (read_start_values(xml_path, fmi, numbering)) {
    d->defaults = s;
    d->defaults.params_dirty = 1;
    d->starts_from_xml = true;
  }

  soa::resize(model_, n);
  data_ = std::make_unique<soa::Data>(model_);
  std::memset(zero_, 0, sizeof zero_);
  reset();
  if (ensure_model() == Status::kError) throw std::runtime_error(message);
}

bool Robot::read_start_values(const std::string& xml_path, FmiVersion version,
                              DecodeVariable numbering) {
  std::ifstream in(xml_path, std::ios::binary);
  if (!in) return false;
  std::stringstream buf;
  buf << in.rdbuf();
  for (const XmlStart& p : parameter_starts(buf.str(), version)) {
    char* end = nullptr;
    const unsigned long vr = std::strtoul(p.value_reference.c_str(), &end, 10);
    int g = 0, idx = 0, count = 0;
    if (p.value_reference.empty() || *end != '\0' ||
        !numbering(*this, static_cast<unsigned>(vr), p.type, g, idx, count) ||
        kGroups[g].causality != kParameter)
      throw std::runtime_error(xml_path + ": parameter '" + p.name + "' has value reference " +
                               p.value_reference + ", which is not a parameter of this FMU");
    // A scalar's start is one number, an array's one per element.
    std::istringstream words(p.start);
    std::string word;
    int e = 0;
    while (words >> word) {
      const double value = std::strtod(word.c_str(), &end);
      if (end == word.c_str() || *end != '\0')
        throw std::runtime_error(xml_path + ": parameter '" + p.name + "': bad start '" + word +
                                 "'");
      if (e < count && set_real(g, idx + e, value) != Status::kOk)
        throw std::runtime_error(xml_path + ": start value of " + message);
      ++e;
    }
    if (e != count)
      throw std::runtime_error(xml_path + ": parameter '" + p.name + "' has " +
                               std::to_string(e) + " start values, expected " +
                               std::to_string(count));
  }
  return true;
}

void Robot::reset() {
  s = desc_->defaults;
  apply_initial_state();
}

void Robot::apply_initial_state() {
  const int n = desc_->n;
  std::copy(s.q0, s.q0 + n, s.q);
  std::copy(s.qd0, s.qd0 + n, s.qd);
  s.outputs_valid = 0;
}

// ------------------------------------------------------------------ variables
bool Robot::decode(unsigned vr, int& group, int& index) {
  group = static_cast<int>(vr / kVrBlock);
  index = static_cast<int>(vr % kVrBlock);
  if (group >= kNumGroups || kGroups[group].is_integer ||
      index >= group_size(group, desc_->n)) {
    message = "unknown value reference " + std::to_string(vr);
    return false;
  }
  return true;
}

bool Robot::decode_integer(unsigned vr, int& group, int& index) {
  group = static_cast<int>(vr / kVrBlock);
  index = static_cast<int>(vr % kVrBlock);
  if (group >= kNumGroups || !kGroups[group].is_integer ||
      index >= group_size(group, desc_->n)) {
    message = "unknown Integer value reference " + std::to_string(vr);
    return false;
  }
  return true;
}

std::string Robot::variable_name(int group, int index) const {
  const GroupInfo& g = kGroups[group];
  for (const ViewInfo& view : kViews)  // the unit-consistent name (force_tip[2], not f_tip[5])
    if (view.group == group && index >= view.offset && index < view.offset + view.width) {
      const std::string tmpl = view.name;
      const size_t at = tmpl.find("{j}");
      return tmpl.substr(0, at) + std::to_string(index - view.offset + 1) + tmpl.substr(at + 3);
    }
  int k = 0, j = index;
  if (g.per_joint) {
    k = index / g.width;
    j = index % g.width;
  }
  std::string label;
  {
    std::string all = g.labels;
    int c = 0;
    size_t start = 0;
    for (size_t i = 0; i <= all.size(); ++i)
      if (i == all.size() || all[i] == ',') {
        if (c++ == j) label = all.substr(start, i - start);
        start = i + 1;
      }
  }
  std::string out, tmpl = g.name;
  for (size_t i = 0; i < tmpl.size(); ++i) {
    if (tmpl[i] == '{' && i + 2 < tmpl.size() && tmpl[i + 2] == '}') {
      const char c = tmpl[i + 1];
      out += c == 'k' ? std::to_string(k + 1) : c == 'j' ? std::to_string(j + 1) : label;
      i += 2;
    } else {
      out += tmpl[i];
    }
  }
  return out;
}

namespace {

// Why `value` may not be stored in `group` (set_real's rules), nullptr when it may. The
// same rules hold for a start value, a robot.txt default and a restored state.
const char* value_problem(int group, double value) {
  // Limits may be infinite (no limit); everything else must be finite.
  const bool inf_ok = is_limit_group(group) &&
                      (group == kG_q_min ? value != HUGE_VAL : value != -HUGE_VAL);
  if (std::isnan(value) || (!std::isfinite(value) && !inf_ok)) return "not a finite number";
  switch (group) {
    case kG_qd_max:
    case kG_tau_max:
    case kG_mass:
    case kG_payload_mass:
    case kG_viscous:
    case kG_coulomb:
    case kG_armature:
      return value < 0.0 ? "must be >= 0" : nullptr;
    case kG_range_policy:
      return value != std::floor(value) || value < 0.0 || value > 3.0
                 ? "must be 0 (ignore), 1 (log), 2 (warning) or 3 (error)"
                 : nullptr;
    case kG_max_substeps:
      return value != std::floor(value) || value < 1.0 || value > 2147483647.0
                 ? "must be an integer >= 1"
                 : nullptr;
    case kG_h_internal:
      return !(value > 0.0) ? "the internal step must be > 0" : nullptr;
    default:
      return nullptr;
  }
}

}  // namespace

Status Robot::set_real(int group, int index, double value) {
  // The name is built only for a message: no allocation on the hot path.
  if (const char* why = value_problem(group, value)) {
    message = variable_name(group, index) + " = " + fmt(value) + ": " + why;
    return Status::kError;
  }
  group_ptr(s, group)[index] = value;
  if (kGroups[group].causality == kParameter && group != kG_q0 && group != kG_qd0 &&
      group != kG_h_internal && !is_limit_group(group) && !kGroups[group].is_integer)
    s.params_dirty = 1;
  s.outputs_valid = 0;
  return Status::kOk;
}

double Robot::get_real(int group, int index) const {
  return group_ptr(const_cast<State&>(s), group)[index];
}

// ------------------------------------------------------------------ model
void Robot::fill_model(soa::Model& m) const {
  const Description& d = *desc_;
  const int n = d.n;
  for (int k = 0; k < n; ++k) {
    m.type[k] = d.type[k] == 0.0 ? soa::kRevolute : soa::kPrismatic;
    m.R_joint[k] = mat3(d.R_joint + 9 * k);
    m.p_joint[k] = soa::Vec3(d.p_joint + 3 * k);
    m.axis[k] = soa::Vec3(d.axis + 3 * k);
    m.mass[k] = s.mass[k];
    m.com[k] = soa::Vec3(s.com + 3 * k);
    m.I_com[k] = sym3(s.inertia + 6 * k);
    m.viscous[k] = s.viscous[k];
    m.coulomb[k] = s.coulomb[k];
    m.armature[k] = s.armature[k];
  }
  m.R_tip = mat3(d.R_tip);
  m.p_tip = soa::Vec3(d.p_tip);
  m.gravity = soa::Vec3(s.gravity);
  m.payload_mass = s.payload_mass[0];
  m.payload_com = soa::Vec3(s.payload_com);
  m.payload_I_com = sym3(s.payload_inertia);
}

bool Robot::inertia_consistent(const State& st, std::string& why) const {
  std::string rule;
  for (int k = 0; k < st.n; ++k) {
    if (!check_inertia(st.mass[k], st.inertia + 6 * k, rule)) {
      why = "link " + std::to_string(k + 1) + " (link[" + std::to_string(k + 1) +
            "].mass, link[" + std::to_string(k + 1) + "].Ixx..Izz): " + rule;
      return false;
    }
  }
  if (!check_inertia(st.payload_mass[0], st.payload_inertia, rule)) {
    why = "payload (payload.mass, payload.Ixx..Izz): " + rule;
    return false;
  }
  return true;
}

bool Robot::check_state(const State& st, std::string& why) const {
  // Inputs and parameters as set_real takes them, the continuous states finite; the
  // outputs are recomputed from these before anyone reads them.
  for (int g = 0; g < kNumGroups; ++g) {
    const bool state = g == kG_q || g == kG_qd;
    if (kGroups[g].causality == kOutput && !state) continue;
    const double* p = group_ptr(const_cast<State&>(st), g);
    for (int i = 0; i < group_size(g, st.n); ++i) {
      const char* rule = state ? (std::isfinite(p[i]) ? nullptr : "not a finite number")
                               : value_problem(g, p[i]);
      if (rule) {
        why = variable_name(g, i) + " = " + fmt(p[i]) + ": " + rule;
        return false;
      }
    }
  }
  if (!std::isfinite(st.time)) {
    why = "time = " + fmt(st.time) + ": not a finite number";
    return false;
  }
  return inertia_consistent(st, why);
}

Status Robot::ensure_model() {
  if (!s.params_dirty) return Status::kOk;
  const int n = desc_->n;
  if (!inertia_consistent(s, message)) return Status::kError;
  // Every scalar was checked finite and in range when set; resources are trusted
  // only after the same check.
  for (int g = 0; g < kNumGroups; ++g) {
    if (kGroups[g].causality != kParameter || is_limit_group(g)) continue;
    const double* p = group_ptr(s, g);
    for (int i = 0; i < group_size(g, n); ++i)
      if (!std::isfinite(p[i])) {
        message = variable_name(g, i) + " is not finite";
        return Status::kError;
      }
  }
  fill_model(model_);
  soa::finalize(model_);
  model_g0_ = model_;
  model_g0_.gravity.setZero();
  model_nc_ = model_;
  std::fill(model_nc_.coulomb.begin(), model_nc_.coulomb.end(), 0.0);
  s.params_dirty = 0;
  s.outputs_valid = 0;
  return Status::kOk;
}

void Robot::rhs(const double* x, double* dx) {
  const int n = desc_->n;
  std::copy(x + n, x + 2 * n, dx);
  MVec qdd(dx + n, n);
  soa::forward_dynamics(model_, *data_, Vec(x, n), Vec(x + n, n), Vec(s.tau, n), s.f_tip, qdd);
}

// y = [q, qd, qdd, p_tip, quat_tip (w, x, y, z), v_tip]
void Robot::eval_outputs(soa::Model& m, const double* q, const double* qd, const double* tau,
                         const double* f_tip, double* y) {
  const int n = desc_->n;
  std::copy(q, q + n, y);
  std::copy(qd, qd + n, y + n);
  MVec qdd(y + 2 * n, n);
  soa::forward_dynamics(m, *data_, Vec(q, n), Vec(qd, n), Vec(tau, n), f_tip, qdd);
  soa::Data& d = *data_;
  double* p = y + 3 * n;
  for (int i = 0; i < 3; ++i) p[i] = d.p_tip[i];
  Eigen::Quaterniond quat(d.R_tip);
  // Scalar first, w >= 0 (the sign is a convention; -quat is the same rotation).
  const double sign = quat.w() < 0.0 ? -1.0 : 1.0;
  p[3] = sign * quat.w();
  p[4] = sign * quat.x();
  p[5] = sign * quat.y();
  p[6] = sign * quat.z();
  // Flange twist V_t = phi_t V_n (eq. 3.18).
  const soa::Vec3 w = d.V[n - 1].head<3>();
  const soa::Vec3 v = d.V[n - 1].tail<3>() + w.cross(d.p_tip - d.O[n - 1]);
  for (int i = 0; i < 3; ++i) {
    p[7 + i] = w[i];
    p[10 + i] = v[i];
  }
}

Status Robot::update_outputs() {
  if (s.outputs_valid) return Status::kOk;
  const Status st = ensure_model();
  if (st == Status::kError) return st;
  const int n = desc_->n;
  double* y = y_[0];
  eval_outputs(model_, s.q, s.qd, s.tau, s.f_tip, y);
  for (int i = 0; i < 3 * n + 13; ++i)
    if (!std::isfinite(y[i])) {
      message = singular_cause(i < 3 * n ? i - 2 * n : -1);
      return Status::kError;
    }
  std::copy(y + 2 * n, y + 3 * n, s.qdd);
  std::copy(y + 3 * n, y + 3 * n + 3, s.p_tip);
  std::copy(y + 3 * n + 3, y + 3 * n + 7, s.quat_tip);
  std::copy(y + 3 * n + 7, y + 3 * n + 13, s.v_tip);
  s.outputs_valid = 1;
  return Status::kOk;
}

// ------------------------------------------------------------------ integration
// Why the forward dynamics gave a non-finite value from finite q, qd, inputs (the
// articulated-body pivots D_k, eq. 3.56, of the last evaluation).
std::string Robot::singular_cause(int joint) const {
  const int n = desc_->n;
  std::string what = joint >= 0 ? "qdd[" + std::to_string(joint + 1) + "]" : "an output";
  for (int k = 0; k < n; ++k)
    if (!(data_->D[k] > 0.0) || !std::isfinite(data_->D[k]))
      return "the forward dynamics gave a non-finite " + what + " at t = " + fmt(s.time) +
             ": singular mass matrix, the links from " + std::to_string(k + 1) +
             " outward have no inertia about joint " + std::to_string(k + 1) +
             "'s axis (articulated inertia " + fmt(data_->D[k]) + ")";
  return "the forward dynamics gave a non-finite " + what + " at t = " + fmt(s.time) +
         " from finite q, qd and inputs";
}

// A non-finite derivative is an error when the mass matrix is singular (an articulated
// inertia D_k not > 0: no step size helps); otherwise it is an overflow of a diverging
// step, which do_step reports as fmi2Discard.
bool Robot::check_rhs(const double* x, const double* dx) {
  const int n = desc_->n;
  for (int i = n; i < 2 * n; ++i)
    if (!std::isfinite(dx[i])) {
      for (int j = 0; j < 2 * n; ++j)
        if (!std::isfinite(x[j])) return true;  // the step diverged
      for (int k = 0; k < n; ++k)
        if (!(data_->D[k] > 0.0) || !std::isfinite(data_->D[k])) {
          message = singular_cause(i - n);
          return false;
        }
      return true;
    }
  return true;
}

// One classical RK4 step x <- x + h/6 (k1 + 2 k2 + 2 k3 + k4), inputs held.
bool Robot::rk4(double h) {
  const int m = 2 * desc_->n;
  const double h2 = 0.5 * h, h6 = h / 6.0;
  rhs(x_, k_[0]);
  if (!check_rhs(x_, k_[0])) return false;
  for (int i = 0; i < m; ++i) xt_[i] = x_[i] + h2 * k_[0][i];
  rhs(xt_, k_[1]);
  if (!check_rhs(xt_, k_[1])) return false;
  for (int i = 0; i < m; ++i) xt_[i] = x_[i] + h2 * k_[1][i];
  rhs(xt_, k_[2]);
  if (!check_rhs(xt_, k_[2])) return false;
  for (int i = 0; i < m; ++i) xt_[i] = x_[i] + h * k_[2][i];
  rhs(xt_, k_[3]);
  if (!check_rhs(xt_, k_[3])) return false;
  for (int i = 0; i < m; ++i)
    x_[i] = x_[i] + h6 * (k_[0][i] + 2.0 * k_[1][i] + 2.0 * k_[2][i] + k_[3][i]);
  return true;
}

Status Robot::do_step(double H) {
  if (!(H > 0.0) || !std::isfinite(H)) {
    message = "communicationStepSize = " + fmt(H) + ": must be finite and > 0";
    return Status::kError;
  }
  const Status st = ensure_model();
  if (st == Status::kError) return st;
  const int n = desc_->n;
  const double h = s.h_internal[0];
  // Whole internal steps, then one shorter step for the remainder (skipped when it is
  // rounding noise of H being a multiple of h).
  const double full = std::floor(H / h);
  const double rest = H - full * h;
  const double substeps = full + (rest > 1e-9 * h ? 1.0 : 0.0);
  if (substeps > s.max_substeps[0]) {
    message = "communicationStepSize = " + fmt(H) + " needs " + fmt(substeps) +
              " substeps of h_internal = " + fmt(h) + ", more than max_substeps = " +
              fmt(s.max_substeps[0]) + " (state unchanged)";
    return Status::kError;
  }
  std::copy(s.q, s.q + n, x_);
  std::copy(s.qd, s.qd + n, x_ + n);
  const long steps = static_cast<long>(full);
  for (long i = 0; i < steps; ++i)
    if (!rk4(h)) return Status::kError;
  if (rest > 1e-9 * h && !rk4(rest)) return Status::kError;
  for (int i = 0; i < 2 * n; ++i)
    if (!std::isfinite(x_[i])) {
      message = "the integration diverged (non-finite " + variable_name(i < n ? kG_q : kG_qd, i % n) +
                "); state kept at the start of the step";
      return Status::kDiscard;
    }
  std::copy(x_, x_ + n, s.q);
  std::copy(x_ + n, x_ + 2 * n, s.qd);
  s.time += H;
  s.outputs_valid = 0;
  return check_limits();
}

Status Robot::check_ranges() {
  for (int k = 0; k < desc_->n; ++k) {
    if (!(s.q_min[k] <= s.q_max[k])) {
      const std::string j = std::to_string(k + 1);
      message = "joint " + j + ": q_min[" + j + "] = " + fmt(s.q_min[k]) +
                " is above q_max[" + j + "] = " + fmt(s.q_max[k]) +
                " (an empty range); set q_min[" + j + "] <= q_max[" + j + "]";
      return Status::kError;
    }
  }
  return Status::kOk;
}

Status Robot::check_limits() {
  const int policy = static_cast<int>(s.range_policy[0]);
  if (policy == kPolicyIgnore) {
    std::memset(s.outside, 0, sizeof s.outside);
    std::memset(s.too_fast, 0, sizeof s.too_fast);
    std::memset(s.over_torque, 0, sizeof s.over_torque);
    return Status::kOk;
  }
  std::string found;
  const int n = desc_->n;
  for (int k = 0; k < n; ++k) {
    // The joint's number as text only for a message (this runs after every step).
    auto jn = [k] { return std::to_string(k + 1); };
    const bool out = s.q[k] < s.q_min[k] || s.q[k] > s.q_max[k];
    if (out && !s.outside[k]) {
      const std::string j = jn();
      found += "q[" + j + "] = " + fmt(s.q[k]) + " left the joint range [q_min[" + j +
               "], q_max[" + j + "]] = [" + fmt(s.q_min[k]) + ", " + fmt(s.q_max[k]) +
               "] at t = " + fmt(s.time) + "\n";
    }
    s.outside[k] = out ? 1 : 0;
    const bool fast = std::abs(s.qd[k]) > s.qd_max[k];
    if (fast && !s.too_fast[k]) {
      const std::string j = jn();
      found += "qd[" + j + "] = " + fmt(s.qd[k]) + " exceeds the speed limit qd_max[" + j +
               "] = " + fmt(s.qd_max[k]) + " at t = " + fmt(s.time) + "\n";
    }
    s.too_fast[k] = fast ? 1 : 0;
    const bool over = std::abs(s.tau[k]) > s.tau_max[k];
    if (over && !s.over_torque[k]) {
      const std::string j = jn();
      found += "tau[" + j + "] = " + fmt(s.tau[k]) + " exceeds the torque limit tau_max[" + j +
               "] = " + fmt(s.tau_max[k]) + " at t = " + fmt(s.time) + "\n";
    }
    s.over_torque[k] = over ? 1 : 0;
  }
  if (found.empty()) return Status::kOk;
  switch (policy) {
    case kPolicyLog:
      infos += found;
      return Status::kOk;
    case kPolicyWarning:
      warnings += found;
      return Status::kWarning;
    default:
      found.pop_back();
      message = found + " (range_policy = 3, error)";
      return Status::kError;
  }
}

// ------------------------------------------------------------------ derivatives
Status Robot::directional_derivative(const unsigned* unknowns, size_t n_unknowns,
                                     const unsigned* knowns, size_t n_knowns,
                                     const double* seed, double* result,
                                     bool states_allowed) {
  const Status st = update_outputs();
  if (st == Status::kError) return st;
  const int n = desc_->n;
  const int ny = 3 * n + 13;
  double dtau[kMaxDof] = {0}, df[6] = {0}, dx[2 * kMaxDof] = {0};
  bool any_state = false, any_input = false;
  for (size_t i = 0; i < n_knowns; ++i) {
    int g, idx;
    if (!decode(knowns[i], g, idx)) return Status::kError;
    if (!std::isfinite(seed[i])) {
      message = "seed for " + variable_name(g, idx) + " is not finite";
      return Status::kError;
    }
    if (g == kG_tau) {
      dtau[idx] += seed[i];
      any_input = true;
    } else if (g == kG_f_tip) {
      df[idx] += seed[i];
      any_input = true;
    } else if (states_allowed && (g == kG_q || g == kG_qd)) {
      dx[(g == kG_q ? 0 : n) + idx] += seed[i];
      any_state = true;
    } else {
      message = variable_name(g, idx) + " is not a known of a directional derivative (" +
                (states_allowed ? "inputs and states" : "inputs") + " only)";
      return Status::kError;
    }
  }
  double* dy = y_[1];
  std::fill(dy, dy + ny, 0.0);
  if (any_input) {
    // qdd = M^-1 (tau - C - J^T f_tip) is affine in the inputs: its change is the
    // forward dynamics at qd = 0 without gravity, driven by the seed (exact).
    MVec dqdd(dy + 2 * n, n);
    soa::forward_dynamics(model_g0_, *data_, Vec(s.q, n), Vec(zero_, n), Vec(dtau, n), df, dqdd);
  }
  double dmax = 0.0;
  if (any_state)
    for (int i = 0; i < 2 * n; ++i) dmax = std::max(dmax, std::abs(dx[i]));
  if (any_state && dmax > 0.0) {  // an all-zero state seed contributes nothing
    // 4th-order central differences along the state seed, Coulomb friction frozen at
    // sign(qd) of the current point (its derivative is zero away from qd = 0).
    const double e = 1e-3 / dmax;  // the step along the seed is 1e-3 in the largest state
    for (int k = 0; k < n; ++k) tau_eff_[k] = s.tau[k] - s.coulomb[k] * sgn(s.qd[k]);
    static const double kStep[4] = {2.0, 1.0, -1.0, -2.0};
    static const double kWeight[4] = {-1.0, 8.0, -8.0, 1.0};
    const double* quat0 = s.quat_tip;
    for (int m = 0; m < 4; ++m) {
      double q[kMaxDof], qd[kMaxDof];
      for (int k = 0; k < n; ++k) {
        q[k] = s.q[k] + kStep[m] * e * dx[k];
        qd[k] = s.qd[k] + kStep[m] * e * dx[n + k];
      }
      double* y = y_[2];
      eval_outputs(model_nc_, q, qd, tau_eff_, s.f_tip, y);
      double* quat = y + 3 * n + 3;
      const double dot = quat[0] * quat0[0] + quat[1] * quat0[1] + quat[2] * quat0[2] +
                         quat[3] * quat0[3];
      if (dot < 0.0)
        for (int i = 0; i < 4; ++i) quat[i] = -quat[i];
      for (int i = 2 * n; i < ny; ++i) dy[i] += kWeight[m] * y[i] / (12.0 * e);
    }
    // q and qd are the states themselves.
    for (int i = 0; i < 2 * n; ++i) dy[i] = dx[i];
  }
  for (size_t i = 0; i < n_unknowns; ++i) {
    int g, idx;
    if (!decode(unknowns[i], g, idx)) return Status::kError;
    int off;
    switch (g) {
      case kG_q: off = 0; break;
      case kG_qd: off = n; break;
      case kG_qdd: off = 2 * n; break;
      case kG_p_tip: off = 3 * n; break;
      case kG_quat_tip: off = 3 * n + 3; break;
      case kG_v_tip: off = 3 * n + 7; break;
      default:
        message = variable_name(g, idx) + " is not an unknown of a directional derivative "
                  "(outputs and derivatives only)";
        return Status::kError;
    }
    result[i] = dy[off + idx];
    if (!std::isfinite(result[i])) {  // never NaN from finite input without an error
      message = "the directional derivative of " + variable_name(g, idx) +
                " is not finite: " + singular_cause(g == kG_qdd ? idx : -1);
      return Status::kError;
    }
  }
  return Status::kOk;
}

}  // namespace soafmu
