//! Ray-casting renderer: per pixel, the fixed camera ray is turned into the world with the
//! frame's camera pose and intersected with the scene's boxes; the hit gives GT ray distance,
//! the instance id and a shaded radiance (procedural albedo, Lambert with the room's lights
//! plus ambient, per-face normals).

use egovox_geom::Se3;

use crate::cameras::RayTable;
use crate::geometry::Hit;
use crate::scene::Scene;
use crate::texture::Rgb;

/// Longest ray cast (m).
pub const MAX_RAY_M: f32 = 60.0;
/// Rays start this far from the camera centre (m).
pub const MIN_RAY_M: f32 = 1e-3;

/// The GT and radiance buffers of one camera at one frame.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Linear radiance per pixel (0 where there is no ray).
    pub radiance: Vec<Rgb>,
    /// Ray distance in mm (0 = no ray or no hit).
    pub depth_mm: Vec<u16>,
    /// Instance id (0 = structure or no hit).
    pub instance: Vec<u16>,
    /// The hit per pixel (prim, face, local point, exact distance).
    pub hits: Vec<Option<Hit>>,
    /// Camera centre in the world.
    pub origin: [f64; 3],
    /// World-frame unit ray per pixel (None where invalid), f32.
    pub world_rays: Vec<Option<[f32; 3]>>,
}

fn mat_f32(pose: &Se3) -> ([[f32; 3]; 3], [f32; 3]) {
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let t = pose.translation.vector;
    (
        std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32)),
        [t.x as f32, t.y as f32, t.z as f32],
    )
}

/// Renders `rows` [row0, row1) of a view into the given output slices (row-major, full width).
#[expect(clippy::too_many_arguments, reason = "slices of one view's buffers")]
fn render_rows(
    scene: &Scene,
    table: &RayTable,
    r: &[[f32; 3]; 3],
    o: [f32; 3],
    row0: usize,
    radiance: &mut [Rgb],
    depth: &mut [u16],
    instance: &mut [u16],
    hits: &mut [Option<Hit>],
    world_rays: &mut [Option<[f32; 3]>],
) {
    let w = table.width;
    for (k, rad) in radiance.iter_mut().enumerate() {
        let idx = row0 * w + k;
        let Some(c) = table.rays[idx] else {
            continue;
        };
        let d = [
            r[0][0] * c[0] + r[0][1] * c[1] + r[0][2] * c[2],
            r[1][0] * c[0] + r[1][1] * c[1] + r[1][2] * c[2],
            r[2][0] * c[0] + r[2][1] * c[1] + r[2][2] * c[2],
        ];
        world_rays[k] = Some(d);
        let Some(hit) = scene.bvh.intersect(o, d, MIN_RAY_M, MAX_RAY_M) else {
            continue;
        };
        let prim = &scene.prims[hit.prim as usize];
        let mm = (hit.t * 1000.0).round().clamp(1.0, 65535.0) as u16;
        depth[k] = mm;
        instance[k] = prim.instance;
        hits[k] = Some(hit);
        let albedo = prim.material.eval(hit.face, hit.local);
        if prim.material.is_emissive() {
            *rad = albedo;
            continue;
        }
        let fb = &scene.bvh.boxes()[hit.prim as usize];
        let axis = usize::from(hit.face / 2);
        let sign = if hit.face % 2 == 1 { 1.0 } else { -1.0 };
        let n = [
            fb.rows[axis][0] * sign,
            fb.rows[axis][1] * sign,
            fb.rows[axis][2] * sign,
        ];
        let p = [
            o[0] + d[0] * hit.t,
            o[1] + d[1] * hit.t,
            o[2] + d[2] * hit.t,
        ];
        let mut light = 0.26 + 0.06 * n[2];
        if let Some(room) = scene.room_at(f64::from(p[0]), f64::from(p[1])) {
            for l in &scene.rooms[room].lights {
                let v = [
                    l.position[0] - p[0],
                    l.position[1] - p[1],
                    l.position[2] - p[2],
                ];
                let d2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
                let inv = 1.0 / d2.sqrt().max(1e-6);
                let ndl = (n[0] * v[0] + n[1] * v[1] + n[2] * v[2]) * inv;
                if ndl > 0.0 {
                    light += l.intensity * ndl * 1.5 / (1.0 + 0.12 * d2);
                }
            }
        }
        *rad = [albedo[0] * light, albedo[1] * light, albedo[2] * light];
    }
}

/// Renders one camera view. `threads` > 1 splits the rows into that many contiguous bands
/// (results do not depend on the split).
pub fn render_view(
    scene: &Scene,
    table: &RayTable,
    t_world_camera: &Se3,
    threads: usize,
) -> RenderedView {
    let (w, h) = (table.width, table.height);
    let n = w * h;
    let mut view = RenderedView {
        width: w,
        height: h,
        radiance: vec![[0.0; 3]; n],
        depth_mm: vec![0; n],
        instance: vec![0; n],
        hits: vec![None; n],
        origin: {
            let t = t_world_camera.translation.vector;
            [t.x, t.y, t.z]
        },
        world_rays: vec![None; n],
    };
    let (r, o) = mat_f32(t_world_camera);
    let threads = threads.clamp(1, h.max(1));
    if threads == 1 {
        render_rows(
            scene,
            table,
            &r,
            o,
            0,
            &mut view.radiance,
            &mut view.depth_mm,
            &mut view.instance,
            &mut view.hits,
            &mut view.world_rays,
        );
        return view;
    }
    let band = h.div_ceil(threads) * w;
    std::thread::scope(|s| {
        let chunks = view
            .radiance
            .chunks_mut(band)
            .zip(view.depth_mm.chunks_mut(band))
            .zip(view.instance.chunks_mut(band))
            .zip(view.hits.chunks_mut(band))
            .zip(view.world_rays.chunks_mut(band))
            .enumerate();
        for (k, ((((rad, dep), ins), hit), wr)) in chunks {
            let r = &r;
            s.spawn(move || render_rows(scene, table, r, o, k * band / w, rad, dep, ins, hit, wr));
        }
    });
    view
}
