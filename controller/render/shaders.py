"""GLSL 3.30 sources of the pigeon program.

Vertex stage: rigid skinning from the ``Bones`` uniform block (one mat4 per
bone, std140, column-major), world-space normals through the inverse
transpose (tibia and tarsus bones may stretch along x).

Fragment stage, in order:

1. plumage shading: Lambert key light + sky/ground hemisphere ambient +
   Blinn-Phong specular (strength by material) + a rim term;
2. iridescence (material 1): the neck patch (purple low, green high) shifts
   towards ``u_iridescent`` at grazing viewing angles;
3. the **gamma LUT**: each channel of the clamped colour is mapped through
   the 1-D LUT (uniform block ``Lut``: L ≤ ``LUT_CAPACITY`` entries × RGB,
   float32) by linear interpolation between entries, exactly
   ``numpy.interp(c, linspace(0, 1, L), lut)``. Identity by default (then
   skipped: ``u_lut_identity``). A uniform block, not a texture: on llvmpipe
   the six texel fetches per pixel cost ~40 % of the frame, the block reads
   about half that.

Integer and half-integer powers are written as products (``x * x * x``,
``x * sqrt(x)``, repeated squaring for the shininess 20 and 60): the same
picture (pixel for pixel at 1280×720 here) as ``pow``, which llvmpipe
evaluates as exp2(log2) per fragment; ~0.8 ms less per 1280×720 frame.

The background is LUT-mapped on the CPU with the same interpolation; the
photodiode patch is cleared to full white/black and bypasses the LUT.
"""

from __future__ import annotations

from controller.render.pigeon_model import BONE_COUNT

#: most LUT entries the shader holds (a 16 KiB std140 uniform block, the GL minimum)
LUT_CAPACITY = 1024

VERTEX_SHADER = f"""
#version 330
layout(std140) uniform Bones {{ mat4 bones[{BONE_COUNT}]; }};
uniform mat4 u_view;
uniform mat4 u_proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in float in_material;
in float in_bone;
out vec3 v_world;
out vec3 v_normal;
out vec3 v_color;
out float v_material;
void main() {{
    mat4 M = bones[int(in_bone + 0.5)];
    vec4 world = M * vec4(in_pos, 1.0);
    v_world = world.xyz;
    v_normal = transpose(inverse(mat3(M))) * in_normal;
    v_color = in_color;
    v_material = in_material;
    gl_Position = u_proj * (u_view * world);
}}
"""

FRAGMENT_SHADER = """
#version 330
#define LUT_CAPACITY """ + str(LUT_CAPACITY) + """
in vec3 v_world;
in vec3 v_normal;
in vec3 v_color;
in float v_material;
uniform vec3 u_cam_pos;
uniform vec3 u_light_dir;
uniform vec3 u_iridescent;
layout(std140) uniform Lut { vec4 lut[LUT_CAPACITY]; };   // rgb = per-channel LUT entry
uniform int u_lut_size;
uniform bool u_lut_identity;
out vec4 f_color;

float lut_channel(float c, int k) {
    float x = clamp(c, 0.0, 1.0) * float(u_lut_size - 1);
    int i = min(int(floor(x)), u_lut_size - 2);
    float lo = lut[i][k];
    float hi = lut[i + 1][k];
    return mix(lo, hi, x - float(i));
}

vec3 apply_lut(vec3 c) {
    if (u_lut_identity) return clamp(c, 0.0, 1.0);
    return vec3(lut_channel(c.r, 0), lut_channel(c.g, 1), lut_channel(c.b, 2));
}

void main() {
    vec3 n = normalize(v_normal);
    vec3 v = normalize(u_cam_pos - v_world);
    if (dot(n, v) < 0.0) n = -n;
    int mat = int(v_material + 0.5);
    float ndv = max(dot(n, v), 0.0);
    vec3 base = v_color;
    if (mat == 1) {
        float grazing = 1.0 - ndv;
        base = mix(v_color, u_iridescent, 0.65 * grazing * sqrt(grazing));   // ^1.5
    }
    float spec_strength = mat == 2 ? 0.55 : (mat == 1 ? 0.30 : (mat == 3 ? 0.18 : 0.05));
    float lambert = max(dot(n, u_light_dir), 0.0);
    vec3 ambient = mix(vec3(0.30, 0.28, 0.26), vec3(0.50, 0.53, 0.58), 0.5 + 0.5 * n.z);
    vec3 h = normalize(u_light_dir + v);
    float s = max(dot(n, h), 0.0);            // Blinn-Phong, shininess 60 (glossy) or 20
    float s2 = s * s;
    float s5 = s2 * s2 * s;
    float s10 = s5 * s5;
    float s20 = s10 * s10;
    float spec = spec_strength * (mat == 2 ? s20 * s20 * s20 : s20);
    float edge = 1.0 - ndv;
    float rim = 0.18 * edge * edge * edge;
    vec3 colour = base * (ambient + 0.75 * lambert) + vec3(spec + rim);
    f_color = vec4(apply_lut(colour), 1.0);
}
"""
