// One instanced draw of a unit cube renders every box of every view into one atlas texture.
// Instance i is the pair (view, box) in `instances[i]`; clip distances keep each view inside its
// tile. The fragment output packs linear depth and the 8-bit grey value with the object id and
// the safe-to-land bit into one RG32Uint texel (R32Float is not renderable on every backend).

enable clip_distances;

struct Globals {
    // Atlas width and height in texels.
    atlas: vec2<f32>,
    near: f32,
    far: f32,
    pad0: u32,
    marker_cells: u32,
    pad: vec2<u32>,
};

struct View {
    // Camera optical centre in the env frame (xyz) and the UAV yaw (w).
    origin: vec4<f32>,
    // fx, fy, cx, cy in pixels of this view.
    intr: vec4<f32>,
    // View width, height, and its tile's top-left corner in the atlas.
    tile: vec4<f32>,
    // Unit vector towards the sun (xyz) and exposure (w).
    sun_dir: vec4<f32>,
    // Sun colour (rgb).
    sun: vec4<f32>,
    // Ambient colour (rgb).
    ambient: vec4<f32>,
};

struct Box {
    // Centre (xyz) and yaw (w).
    center: vec4<f32>,
    // Half extents (xyz) and the marker's side length (w, platforms only).
    half: vec4<f32>,
    // Object id, kind (0 floor, 1 wall, 2 platform), material index, unused.
    info: vec4<u32>,
};

struct Material {
    base: vec4<f32>,
    alt: vec4<f32>,
    kind: vec4<u32>,
};

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var<storage, read> views: array<View>;
@group(0) @binding(2) var<storage, read> boxes: array<Box>;
@group(0) @binding(3) var<storage, read> instances: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read> materials: array<Material>;

struct VsOut {
    @builtin(position) pos: vec4<f32>,
    @builtin(clip_distances) clip: array<f32, 4>,
    @location(0) depth: f32,
    // Marker coordinates in checker cells from the (+x, +y) corner; negative off the marker.
    @location(1) marker: vec2<f32>,
    @location(2) @interpolate(flat) low_gray: f32,
    // Object id (bits 0-6) and safe-to-land bit (7).
    @location(3) @interpolate(flat) id_seg: u32,
    // High fidelity: pattern coordinates (rotated, in pattern cells), the face's light (sun and
    // ambient, times exposure), the material's two colours, its pattern and noise salt.
    @location(4) pattern_uv: vec2<f32>,
    @location(5) @interpolate(flat) light: vec3<f32>,
    @location(6) @interpolate(flat) base: vec3<f32>,
    @location(7) @interpolate(flat) alt: vec3<f32>,
    @location(8) @interpolate(flat) pattern: vec2<u32>,
};

// The fragment stage may not take the struct that carries clip distances. Each fragment entry
// point reads only the outputs it needs (not even the fragment position): interpolation is much
// of the cost on a software rasteriser, and so is reading storage buffers per fragment.
struct FsLowIn {
    @location(0) depth: f32,
    @location(1) marker: vec2<f32>,
    @location(2) @interpolate(flat) low_gray: f32,
    @location(3) @interpolate(flat) id_seg: u32,
};

struct FsHighIn {
    @location(0) depth: f32,
    @location(1) marker: vec2<f32>,
    @location(3) @interpolate(flat) id_seg: u32,
    @location(4) pattern_uv: vec2<f32>,
    @location(5) @interpolate(flat) light: vec3<f32>,
    @location(6) @interpolate(flat) base: vec3<f32>,
    @location(7) @interpolate(flat) alt: vec3<f32>,
    @location(8) @interpolate(flat) pattern: vec2<u32>,
};

// Faces: +z (top), -z, +x, -x, +y, -y. Tangents a, b with a x b = n: counter-clockwise from outside.
const FACE_N = array<vec3<f32>, 6>(
    vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(0.0, 0.0, -1.0), vec3<f32>(1.0, 0.0, 0.0),
    vec3<f32>(-1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, -1.0, 0.0));
const FACE_A = array<vec3<f32>, 6>(
    vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 1.0, 0.0),
    vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(1.0, 0.0, 0.0));
const FACE_B = array<vec3<f32>, 6>(
    vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 0.0, 1.0),
    vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
const QUAD = array<vec2<f32>, 6>(
    vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
    vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0));

fn rotz(v: vec3<f32>, yaw: f32) -> vec3<f32> {
    let c = cos(yaw);
    let s = sin(yaw);
    return vec3<f32>(c * v.x - s * v.y, s * v.x + c * v.y, v.z);
}

@vertex
fn vs_main(@builtin(vertex_index) vi: u32, @builtin(instance_index) ii: u32) -> VsOut {
    let inst = instances[ii];
    let view = views[inst.x];
    let b = boxes[inst.y];
    let face = vi / 6u;
    let q = QUAD[vi % 6u];
    let unit = FACE_N[face] + q.x * FACE_A[face] + q.y * FACE_B[face];
    let local = unit * b.half.xyz;
    let world = b.center.xyz + rotz(local, b.center.w);
    // Env -> body (level UAV) -> camera: x forward, y right, z down the optical axis.
    let body = rotz(world - view.origin.xyz, -view.origin.w);
    let cam = vec3<f32>(body.x, -body.y, -body.z);
    let z = cam.z;
    // Pixel coordinates times z: linear in clip space, so usable as clip distances.
    let uz = view.intr.z * z + view.intr.x * cam.x;
    let vz = view.intr.w * z + view.intr.y * cam.y;
    let ax = view.tile.z * z + uz;
    let ay = view.tile.w * z + vz;
    var out: VsOut;
    out.pos = vec4<f32>(2.0 * ax / g.atlas.x - z, z - 2.0 * ay / g.atlas.y,
                        (z - g.near) * g.far / (g.far - g.near), z);
    out.clip[0] = uz;
    out.clip[1] = view.tile.x * z - uz;
    out.clip[2] = vz;
    out.clip[3] = view.tile.y * z - vz;
    out.depth = z;
    let kind = b.info.y;
    let top = kind == 2u && face == 0u;
    out.marker = vec2<f32>(-1.0);
    if top && b.half.w > 0.0 {
        out.marker = (b.half.xy - local.xy) / b.half.w * f32(g.marker_cells);
    }
    if kind == 0u {
        out.low_gray = LOW_FLOOR;
    } else if kind == 1u {
        out.low_gray = LOW_WALL;
    } else if top {
        out.low_gray = LOW_TOP;
    } else {
        out.low_gray = LOW_SIDE;
    }
    out.id_seg = b.info.x | (select(0u, 1u, top) << 7u);
    // High fidelity, all per vertex or per face: texture coordinates in the face's plane
    // (box-local, so textures move with platforms), rotated and scaled by the material.
    let m = materials[b.info.z];
    var uv = local.xy;
    if face == 2u || face == 3u {
        uv = local.yz;
    } else if face == 4u || face == 5u {
        uv = local.xz;
    }
    let cr = cos(m.alt.w);
    let sr = sin(m.alt.w);
    out.pattern_uv = vec2<f32>(cr * uv.x - sr * uv.y, sr * uv.x + cr * uv.y) / m.base.w;
    let n = rotz(FACE_N[face], b.center.w);
    out.light = (view.ambient.xyz + view.sun.xyz * max(dot(n, view.sun_dir.xyz), 0.0)) * view.sun_dir.w;
    out.base = m.base.xyz;
    out.alt = m.alt.xyz;
    out.pattern = vec2<u32>(m.kind.x, b.info.z);
    return out;
}

// Marker square at marker coordinates m: 0 off the marker, 1 dark, 2 light.
fn marker_square(m: vec2<f32>) -> u32 {
    let n = f32(g.marker_cells);
    if m.x < 0.0 || m.y < 0.0 || m.x >= n || m.y >= n {
        return 0u;
    }
    return 1u + ((u32(m.x) + u32(m.y)) & 1u);
}

fn pack(depth: f32, gray: f32, id_seg: u32) -> vec2<u32> {
    return vec2<u32>(bitcast<u32>(depth), u32(round(clamp(gray, 0.0, 1.0) * 255.0)) | (id_seg << 8u));
}

@fragment
fn fs_low(in: FsLowIn) -> @location(0) vec2<u32> {
    var gray = in.low_gray;
    let sq = marker_square(in.marker);
    if sq == 1u {
        gray = MARKER_DARK;
    } else if sq == 2u {
        gray = MARKER_LIGHT;
    }
    return pack(in.depth, gray, in.id_seg);
}

fn hash_u(x: u32) -> u32 {
    var h = x * 747796405u + 2891336453u;
    h = ((h >> ((h >> 28u) + 4u)) ^ h) * 277803737u;
    return (h >> 22u) ^ h;
}

fn hash2(p: vec2<f32>, salt: u32) -> f32 {
    let i = vec2<i32>(floor(p));
    let h = hash_u(bitcast<u32>(i.x) ^ hash_u(bitcast<u32>(i.y) ^ hash_u(salt)));
    return f32(h & 0xffffu) / 65535.0;
}

fn value_noise(p: vec2<f32>, salt: u32) -> f32 {
    let i = floor(p);
    let f = p - i;
    let u = f * f * (3.0 - 2.0 * f);
    let a = hash2(i, salt);
    let b = hash2(i + vec2<f32>(1.0, 0.0), salt);
    let c = hash2(i + vec2<f32>(0.0, 1.0), salt);
    let d = hash2(i + vec2<f32>(1.0, 1.0), salt);
    return mix(mix(a, b, u.x), mix(c, d, u.x), u.y);
}

// Blend factor between a material's two colours at pattern coordinates q.
fn pattern_t(kind: u32, q: vec2<f32>, salt: u32) -> f32 {
    switch kind {
        case 1u: {
            return f32((i32(floor(q.x)) + i32(floor(q.y))) & 1);
        }
        case 2u: {
            return step(0.5, fract(q.x));
        }
        case 3u: {
            return 0.65 * value_noise(q, salt) + 0.35 * value_noise(q * 2.7 + 17.0, salt);
        }
        case 4u: {
            let f = fract(q);
            return select(0.25 * hash2(q, salt), 1.0, min(f.x, f.y) < 0.07);
        }
        case 5u: {
            return smoothstep(0.2, 0.8, fract(q.x + 1.5 * value_noise(q * vec2<f32>(0.3, 3.0), salt)));
        }
        default: {
            return 0.2 * value_noise(q * 0.5, salt);
        }
    }
}

// Default colours of low fidelity (grey, no lighting).
const LOW_FLOOR: f32 = 0.30;
const LOW_WALL: f32 = 0.50;
const LOW_TOP: f32 = 0.80;
const LOW_SIDE: f32 = 0.60;
const MARKER_DARK: f32 = 0.05;
const MARKER_LIGHT: f32 = 0.95;

@fragment
fn fs_high(in: FsHighIn) -> @location(0) vec2<u32> {
    var albedo = mix(in.base, in.alt, pattern_t(in.pattern.x, in.pattern_uv, in.pattern.y));
    let sq = marker_square(in.marker);
    if sq == 1u {
        albedo = vec3<f32>(0.03);
    } else if sq == 2u {
        albedo = vec3<f32>(0.85);
    }
    let luma = dot(albedo * in.light, vec3<f32>(0.2126, 0.7152, 0.0722));
    return pack(in.depth, pow(clamp(luma, 0.0, 1.0), 1.0 / 2.2), in.id_seg);
}
