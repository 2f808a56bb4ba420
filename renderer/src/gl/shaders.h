// GLSL sources of the GPU methods. Positions are in volume index space (voxel centres at
// integers, the box from -0.5 to n-0.5); lengths in mm come from the LPS pixel positions.
#pragma once

namespace fluoro::gl::shaders {

inline constexpr const char* kVersion = "#version 450 core\n";

// A full-screen triangle; instance i of a slice pass is its plane (or plane pair).
inline constexpr const char* kVertex = R"(#version 450 core
flat out int v_instance;
void main() {
  vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
  v_instance = gl_InstanceID;
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
)";

// Shared by every fragment shader (after "#version" and the variant's #defines): the pixel's
// ray and the volume's mu. LINEAR_MU: the model's piecewise-linear mu computed in the shader,
// the same function as its LUT without the dependent fetch.
inline constexpr const char* kCommon = R"(
uniform sampler3D u_volume;   // h = HU / 32767 (R16_SNORM, R16F or R32F), padding clamped to -1024
uniform sampler1D u_lut;      // mu (mm^-1) over HU, see Attenuation::lut()
uniform vec2 u_lut_map;       // LUT: snorm value -> LUT texture coordinate (x * h + y)
uniform vec4 u_mu_a;          // LINEAR_MU (Attenuation::pieces): h <= 0: max(0, x h + y);
uniform vec3 u_mu_b;          //   0 < h <= u_mu_b.x: z h + w; above: u_mu_b.y h + u_mu_b.z
uniform vec3 u_dims;          // voxels per axis
uniform vec3 u_src;           // source, index space
uniform vec3 u_pix0, u_pix_u, u_pix_v;   // pixel (i, j) centre = pix0 + (i+.5) pix_u + (j+.5) pix_v
uniform vec3 u_src_mm;        // the same in LPS mm, for lengths
uniform vec3 u_mm0, u_mm_u, u_mm_v;

float mu_at(vec3 x) {
  float h = texture(u_volume, (x + 0.5) / u_dims).r;
#ifdef LINEAR_MU
  return h <= 0.0 ? max(0.0, h * u_mu_a.x + u_mu_a.y)
                  : (h <= u_mu_b.x ? h * u_mu_a.z + u_mu_a.w : h * u_mu_b.y + u_mu_b.z);
#else
  return texture(u_lut, h * u_lut_map.x + u_lut_map.y).r;
#endif
}
vec3 pixel_index() { return u_pix0 + gl_FragCoord.x * u_pix_u + gl_FragCoord.y * u_pix_v; }
float ray_length_mm() {
  return length(u_mm0 + gl_FragCoord.x * u_mm_u + gl_FragCoord.y * u_mm_v - u_src_mm);
}
)";

// SKIP_EMPTY: samples are taken in groups of u_group; a group whose midpoint lies in a brick
// that is empty with all its neighbours (u_occupancy, see Renderer) is skipped. Empty means
// every voxel the group's trilinear samples can touch is <= -1000 HU, where mu is exactly 0, so
// skipping changes nothing but the time: the samples stay on the same grid.
// CHANNELS (Beam): the samples accumulate the densities of soft tissue and bone (MaterialModel,
// the same function as its CPU twin) instead of mu, and the output is areal density, g/cm^2:
// (tissue, bone, iodine, 0). IODINE adds a second march over the part of the ray inside the
// vessels' bounding box, where the boluses' concentration is evaluated at the frame's time.
inline constexpr const char* kRaymarch = R"(
uniform float u_step;         // voxels (index space)
uniform int u_group;             // samples per group (group length <= one brick)
#ifdef SKIP_EMPTY
uniform sampler3D u_occupancy;   // R8, one texel per brick, dilated by one brick
uniform vec3 u_occ_dims;         // bricks per axis * brick size
#endif
#ifdef CHANNELS
uniform vec3 u_mat;              // rho_tissue, rho_bone (g/cm^3), 1 / hu_bone
#define ACC vec2
ACC sample_at(vec3 x) {
  float hu = texture(u_volume, (x + 0.5) / u_dims).r * 32767.0;
  if (hu <= 0.0) return vec2(u_mat.x * max(0.0, 1.0 + hu * 0.001), 0.0);
  float f = hu * u_mat.z;
  return vec2(u_mat.x * max(0.0, 1.0 - f), u_mat.y * f);
}
layout(location = 0) out vec4 o_c;
#else
#define ACC float
ACC sample_at(vec3 x) { return mu_at(x); }
layout(location = 0) out float o_p;
#endif
#ifdef IODINE
uniform sampler3D u_vessel_bricks;   // R8, one texel per brick of the box: vessel within reach
uniform vec3 u_vbrick_dims;          // bricks per axis * brick size
uniform sampler3D u_site0, u_site1, u_site2, u_site3;   // RG16F over the vessels' box (border
                                 // 0): the vessel mask and the geodesic distance (mm) from a site
uniform vec3 u_vlo, u_vdims;     // the box: first voxel (index space) and voxels per axis
uniform vec4 u_bolus_a[8];       // time since the start (s), 1 / speed (s/mm), peak (mg/ml), alpha
uniform vec4 u_bolus_site[8];    // one-hot: which site's distance the bolus travels
uniform float u_bolus_rate[8];   // 1 / tau_peak (1/s)
// SITES (1-4) and BOLUSES (1-8) are compiled in: a loop with a uniform bound costs llvmpipe
// as much as four unrolled boluses (measured), and llvmpipe fetches inside a branch for every lane whatever the
// branch decides (three unused fetches measured +35 ms at 256x256).
float iodine_at(vec3 x) {        // mg/ml
  vec3 c = (x - u_vlo + 0.5) / u_vdims;
  vec2 md = texture(u_site0, c).rg;
  if (md.r == 0.0) return 0.0;
  vec4 d = vec4(md.g, 0.0, 0.0, 0.0);
#if SITES > 1
  d.y = texture(u_site1, c).g;
#endif
#if SITES > 2
  d.z = texture(u_site2, c).g;
#endif
#if SITES > 3
  d.w = texture(u_site3, c).g;
#endif
  float sum = 0.0;
  for (int b = 0; b < BOLUSES; ++b) {   // a constant bound: unrolled
    vec4 a = u_bolus_a[b];
    float r = (a.x - dot(d, u_bolus_site[b]) * a.y) * u_bolus_rate[b];   // tau / tau_peak
    // g = r^alpha exp(alpha (1 - r)) = exp(alpha (ln r + 1 - r)), zero before arrival
    if (r > 0.0) sum += a.z * exp(a.w * (log(r) + 1.0 - r));
  }
  return md.r * sum;
}
#endif
bool clip(vec3 lo, vec3 hi, vec3 dl, inout float t0, inout float t1) {   // the segment in a box
  for (int a = 0; a < 3; ++a) {
    if (abs(dl[a]) < 1e-20) {
      if (u_src[a] < lo[a] || u_src[a] > hi[a]) return false;
    } else {
      float ta = (lo[a] - u_src[a]) / dl[a], tb = (hi[a] - u_src[a]) / dl[a];
      t0 = max(t0, min(ta, tb));
      t1 = min(t1, max(ta, tb));
    }
  }
  return t1 > t0;
}
void main() {
  vec3 dl = pixel_index() - u_src;
  float t0 = 0.0, t1 = 1.0;   // the segment source -> pixel, clipped to the box
  ACC sum = ACC(0.0);
  float len = ray_length_mm();
  if (clip(vec3(-0.5), u_dims - 0.5, dl, t0, t1)) {
    int n = max(1, int(ceil((t1 - t0) * length(dl) / u_step)));
    float dt = (t1 - t0) / float(n);
#ifdef SKIP_EMPTY
    for (int g = 0; g < n; g += u_group) {
      int e = min(n, g + u_group);
      vec3 mid = u_src + (t0 + 0.5 * float(g + e) * dt) * dl;
      if (texture(u_occupancy, (mid + 0.5) / u_occ_dims).r == 0.0) continue;
      for (int k = g; k < e; ++k) sum += sample_at(u_src + (t0 + (float(k) + 0.5) * dt) * dl);
    }
#else
    for (int k = 0; k < n; ++k) sum += sample_at(u_src + (t0 + (float(k) + 0.5) * dt) * dl);
#endif
    sum *= dt * len;   // midpoint rule, mm
  }
#ifdef CHANNELS
  float iodine = 0.0;
#ifdef IODINE
  float v0 = 0.0, v1 = 1.0;
  if (clip(u_vlo - 0.5, u_vlo + u_vdims - 0.5, dl, v0, v1)) {
    int n = max(1, int(ceil((v1 - v0) * length(dl) / u_step)));
    float dt = (v1 - v0) / float(n);
    for (int g = 0; g < n; g += u_group) {   // groups as SKIP_EMPTY's, over vessel bricks
      int e = min(n, g + u_group);
      vec3 mid = u_src + (v0 + 0.5 * float(g + e) * dt) * dl;
      if (texture(u_vessel_bricks, (mid - u_vlo + 0.5) / u_vbrick_dims).r == 0.0) continue;
      for (int k = g; k < e; ++k) iodine += iodine_at(u_src + (v0 + (float(k) + 0.5) * dt) * dl);
    }
    iodine *= dt * len * 1e-3;   // mg/ml * mm -> g/cm^3 * mm
  }
#endif
  o_c = vec4(sum, iodine, 0.0) * 0.1;   // g/cm^3 * mm -> g/cm^2
#else
  o_p = sum;
#endif
}
)";

// Beam, second pass: the spectral sum of each pixel's areal densities. One texel per bin:
// (mu/rho of tissue, bone, iodine in cm^2/g, fluence), the fluences summing to 1.
inline constexpr const char* kSpectral = R"(
uniform sampler2D u_channels;
uniform sampler1D u_bins;
uniform int u_nbins;
layout(location = 0) out float o_p;
void main() {
  vec3 a = texelFetch(u_channels, ivec2(gl_FragCoord.xy), 0).rgb;
  float s = 0.0;
  for (int k = 0; k < u_nbins; ++k) {
    vec4 b = texelFetch(u_bins, k, 0);
    s += b.w * exp(-dot(b.xyz, a));
  }
  o_p = -log(max(s, 1e-37));
}
)";

// One plane of the stack per instance: mu at the ray's crossing times the length of the ray
// inside this plane's slab and inside the box (so rays entering through a side face, or
// starting inside the volume, count only what they cross), added into a float target
// (GL_ONE, GL_ONE).
inline constexpr const char* kSlices = R"(
uniform int u_axis;           // stack axis
uniform float u_first, u_spacing;   // plane k at index coordinate first + k * spacing
flat in int v_instance;
layout(location = 0) out float o_p;
void main() {
  vec3 dl = pixel_index() - u_src;
  float da = dl[u_axis];
  if (abs(da) < 1e-20) discard;
  float tc = (u_first + float(v_instance) * u_spacing - u_src[u_axis]) / da;
  float half_dt = 0.5 * abs(u_spacing / da);
  float t0 = max(0.0, tc - half_dt), t1 = min(1.0, tc + half_dt);
  for (int a = 0; a < 3; ++a) {   // the box, all three axes (end planes lie on the faces)
    if (abs(dl[a]) < 1e-20) {
      if (u_src[a] < -0.5 || u_src[a] > u_dims[a] - 0.5) discard;
    } else {
      float ta = (-0.5 - u_src[a]) / dl[a], tb = (u_dims[a] - 0.5 - u_src[a]) / dl[a];
      t0 = max(t0, min(ta, tb));
      t1 = min(t1, max(ta, tb));
    }
  }
  if (t1 <= t0) discard;
  // Sample on the plane, or where the clipped piece is if the plane point lies outside it.
  o_p = mu_at(u_src + clamp(tc, t0, t1) * dl) * (t1 - t0) * ray_length_mm();
}
)";

// The founding paper (Muniyandi, Cotin et al., section 3.2): two slices per pass; each slice's
// alpha A = mu * dd is an 8-bit value (dd the constant slice spacing in mm, no obliquity
// correction); the pass writes I_s = I_t0 A_t0 (1 - A_t1) + I_t1 A_t1 (here I_t = 0: the
// slices attenuate, they do not emit) and A_s = (1 - A_t0)(1 - A_t1), quantised to 8 bits like
// the register combiners' output, and the hardware blends it with (GL_ONE, GL_SRC_ALPHA) into
// an 8-bit framebuffer that starts at 1 (I0): I_d' = I_s + I_d A_s.
inline constexpr const char* kSeed = R"(
uniform int u_axis;
uniform float u_first, u_spacing;  // plane j at first + j * spacing; instance k draws 2k, 2k+1
uniform int u_planes;
uniform float u_dd_mm;             // constant slice spacing in mm (the paper's delta d)
flat in int v_instance;
layout(location = 0) out vec4 o_c;
float q8(float a) { return floor(clamp(a, 0.0, 1.0) * 255.0 + 0.5) / 255.0; }
bool plane_alpha(int j, vec3 dl, out float a) {
  a = 0.0;
  if (j < 0 || j >= u_planes) return false;
  float da = dl[u_axis];
  if (abs(da) < 1e-20) return false;
  float t = (u_first + float(j) * u_spacing - u_src[u_axis]) / da;
  if (t <= 0.0 || t > 1.0) return false;
  vec3 x = u_src + t * dl;
  if (any(lessThan(x, vec3(-0.5))) || any(greaterThan(x, u_dims - 0.5))) return false;
  a = q8(mu_at(x) * u_dd_mm);       // the 8-bit alpha texel
  return true;
}
void main() {
  vec3 dl = pixel_index() - u_src;
  float a0, a1;
  bool h0 = plane_alpha(2 * v_instance, dl, a0);
  bool h1 = plane_alpha(2 * v_instance + 1, dl, a1);
  if (!h0 && !h1) discard;
  o_c = vec4(0.0, 0.0, 0.0, q8((1.0 - a0) * (1.0 - a1)));
}
)";

}  // namespace fluoro::gl::shaders
