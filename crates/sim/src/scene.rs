//! Procedural scenes: 1 to 4 connected rooms (walls with door openings, floors, ceilings,
//! windows) furnished with multi-part objects that stand on the floor or hang on walls.
//!
//! Layout is generated in integer centimetres so that shared walls line up exactly. Walls are
//! boxes of [`WALL_THICKNESS_M`] centred on the room edges; a wall shared by two rooms is one wall
//! (one SceneScript `make_wall`). Doors are openings (no door leaf) in shared walls; windows are
//! window objects on exterior walls (they do not cut the wall). No object intersects another
//! object, a wall or a door's keep-out zone, and the walkable free space stays connected.

use std::ops::Range;

use egovox_geom::{Obb, Se3, intersection_volume};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::SimError;
use crate::freespace::{FreeGrid, Passage};
use crate::furniture::{ObjectModel, build_object, random_color_in};
use crate::geometry::{BoxPrim, Bvh, SurfaceKind};
use crate::noise::hash_words;
use crate::taxonomy::ObjectClass;
use crate::texture::Material;

/// Wall thickness (m).
pub const WALL_THICKNESS_M: f64 = 0.1;
/// Radius of the walker's body: free space keeps this clearance from walls and furniture (m).
pub const BODY_RADIUS_M: f64 = 0.25;
/// Side of a free-space grid cell (m).
pub const GRID_RES_M: f64 = 0.1;
/// First SceneScript id of doors (walls count from 0; windows and boxes use instance ids).
pub const DOOR_ID_BASE: u32 = 1000;

/// A point light under the ceiling.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// World position (m).
    pub position: [f32; 3],
    /// Intensity (unitless, ~1).
    pub intensity: f32,
}

/// What a room is furnished as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoomKind {
    /// Sofa, table, chairs, lamp, shelf, plants.
    Living,
    /// Bed, dresser, cabinet, lamp, chair.
    Bedroom,
    /// Table with chairs, cabinet, shelf, plants.
    Dining,
    /// Desk (table), chair, shelves, cabinet, lamp.
    Office,
}

/// A rectangular room; the rectangle is the wall centre lines.
#[derive(Debug, Clone)]
pub struct Room {
    /// Min x (m).
    pub x0: f64,
    /// Min y (m).
    pub y0: f64,
    /// Max x (m).
    pub x1: f64,
    /// Max y (m).
    pub y1: f64,
    /// Furnishing kind.
    pub kind: RoomKind,
    /// Lights of the room.
    pub lights: Vec<Light>,
}

impl Room {
    /// Whether (x, y) is inside the wall centre-line rectangle (inclusive).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }

    /// Floor area inside the walls (m^2).
    pub fn area(&self) -> f64 {
        (self.x1 - self.x0 - WALL_THICKNESS_M) * (self.y1 - self.y0 - WALL_THICKNESS_M)
    }

    /// The interior rectangle (inside the wall faces) shrunk by `margin`: (min, max).
    pub fn interior(&self, margin: f64) -> ([f64; 2], [f64; 2]) {
        let m = WALL_THICKNESS_M / 2.0 + margin;
        ([self.x0 + m, self.y0 + m], [self.x1 - m, self.y1 - m])
    }
}

/// A straight wall (SceneScript `make_wall`): centre line from `a` to `b` on the floor.
#[derive(Debug, Clone)]
pub struct Wall {
    /// SceneScript id.
    pub id: u32,
    /// Start of the centre line (x, y), m.
    pub a: [f64; 2],
    /// End of the centre line (x, y), m.
    pub b: [f64; 2],
    /// Height (m).
    pub height: f64,
    /// Thickness (m).
    pub thickness: f64,
    /// Rooms on either side (1 = exterior wall, 2 = shared wall).
    pub rooms: Vec<usize>,
}

/// A door opening in a shared wall (SceneScript `make_door`).
#[derive(Debug, Clone)]
pub struct Door {
    /// SceneScript id (from [`DOOR_ID_BASE`]).
    pub id: u32,
    /// The wall it is cut into (written as both wall0_id and wall1_id).
    pub wall: u32,
    /// Centre of the opening (x, y on the wall centre line; z = height / 2).
    pub center: [f64; 3],
    /// Opening width (m).
    pub width: f64,
    /// Opening height (m).
    pub height: f64,
    /// The two rooms it connects.
    pub rooms: [usize; 2],
    /// Whether the wall runs along x (else along y).
    pub along_x: bool,
}

/// A window (SceneScript `make_window`; also a `window` object with the same id as instance).
#[derive(Debug, Clone)]
pub struct WindowOpening {
    /// Instance id of the window object.
    pub id: u32,
    /// The wall it sits on.
    pub wall: u32,
    /// Centre of the window on the wall centre line (z = centre height).
    pub center: [f64; 3],
    /// Width (m).
    pub width: f64,
    /// Height (m).
    pub height: f64,
}

/// An object instance: class, box and its parts among the scene's boxes.
#[derive(Debug, Clone)]
pub struct SceneObject {
    /// Instance id (1-based; the value in instance masks).
    pub instance: u16,
    /// Class.
    pub class: ObjectClass,
    /// Oriented box (T_world_object, size).
    pub obb: Obb,
    /// Yaw of the object about world z (rad).
    pub yaw: f64,
    /// Room it stands in.
    pub room: usize,
    /// Its parts: a range of [`Scene::prims`].
    pub prims: Range<usize>,
}

/// A whole generated scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Seed it was generated from.
    pub seed: u64,
    /// Ceiling height (m).
    pub ceiling_height: f64,
    /// Rooms.
    pub rooms: Vec<Room>,
    /// Walls.
    pub walls: Vec<Wall>,
    /// Doors.
    pub doors: Vec<Door>,
    /// Windows.
    pub windows: Vec<WindowOpening>,
    /// Object instances.
    pub objects: Vec<SceneObject>,
    /// Every box of the scene (structure first, then object parts).
    pub prims: Vec<BoxPrim>,
    /// Ray-casting hierarchy over `prims`.
    pub bvh: Bvh,
    /// Walkable free space (body radius applied).
    pub free: FreeGrid,
}

impl Scene {
    /// Index of the room whose rectangle contains (x, y), if any.
    pub fn room_at(&self, x: f64, y: f64) -> Option<usize> {
        self.rooms.iter().position(|r| r.contains(x, y))
    }

    /// The object with instance id `instance`.
    pub fn object(&self, instance: u16) -> Option<&SceneObject> {
        self.objects.iter().find(|o| o.instance == instance)
    }
}

#[derive(Debug, Clone, Copy)]
struct RoomCm {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl RoomCm {
    fn overlaps(&self, o: &RoomCm) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }
}

#[derive(Debug, Clone)]
struct WallCm {
    /// true: runs along x at y = c; false: runs along y at x = c.
    along_x: bool,
    c: i32,
    lo: i32,
    hi: i32,
    rooms: Vec<usize>,
}

fn cm(v: i32) -> f64 {
    f64::from(v) / 100.0
}

/// Rooms: the first at the origin, each next one attached to a side of an earlier one with at
/// least 1.6 m of shared wall. Returns the rooms and (parent, child) pairs.
fn layout_rooms(rng: &mut ChaCha8Rng, n: usize) -> (Vec<RoomCm>, Vec<(usize, usize)>) {
    let size = |rng: &mut ChaCha8Rng| rng.random_range(30..=60) * 10;
    let (w, d) = (size(rng), size(rng));
    let mut rooms = vec![RoomCm {
        x0: 0,
        y0: 0,
        x1: w,
        y1: d,
    }];
    let mut pairs = Vec::new();
    let mut tries = 0;
    while rooms.len() < n && tries < 500 {
        tries += 1;
        let p = rooms[rng.random_range(0..rooms.len())];
        let (w, d) = (size(rng), size(rng));
        let side = rng.random_range(0..4);
        let min_overlap = 160;
        let cand = match side {
            0 | 1 => {
                // East / west: overlap along y.
                let lo = p.y0 - d + min_overlap;
                let hi = p.y1 - min_overlap;
                if lo > hi {
                    continue;
                }
                let y0 = rng.random_range(lo / 10..=hi / 10) * 10;
                let x0 = if side == 0 { p.x1 } else { p.x0 - w };
                RoomCm {
                    x0,
                    y0,
                    x1: x0 + w,
                    y1: y0 + d,
                }
            }
            _ => {
                let lo = p.x0 - w + min_overlap;
                let hi = p.x1 - min_overlap;
                if lo > hi {
                    continue;
                }
                let x0 = rng.random_range(lo / 10..=hi / 10) * 10;
                let y0 = if side == 2 { p.y1 } else { p.y0 - d };
                RoomCm {
                    x0,
                    y0,
                    x1: x0 + w,
                    y1: y0 + d,
                }
            }
        };
        if rooms.iter().any(|r| r.overlaps(&cand)) {
            continue;
        }
        let parent = rooms
            .iter()
            .position(|r| r.x0 == p.x0 && r.y0 == p.y0 && r.x1 == p.x1 && r.y1 == p.y1)
            .unwrap_or(0);
        pairs.push((parent, rooms.len()));
        rooms.push(cand);
    }
    (rooms, pairs)
}

/// Unique wall segments: per line, elementary intervals labelled with the rooms on them, merged
/// into maximal runs with the same rooms.
fn build_walls(rooms: &[RoomCm]) -> Vec<WallCm> {
    // (along_x, c, lo, hi, room)
    let mut edges = Vec::new();
    for (i, r) in rooms.iter().enumerate() {
        edges.push((true, r.y0, r.x0, r.x1, i));
        edges.push((true, r.y1, r.x0, r.x1, i));
        edges.push((false, r.x0, r.y0, r.y1, i));
        edges.push((false, r.x1, r.y0, r.y1, i));
    }
    let mut lines: Vec<(bool, i32)> = edges.iter().map(|e| (e.0, e.1)).collect();
    lines.sort();
    lines.dedup();
    let mut walls = Vec::new();
    for (along_x, c) in lines {
        let on: Vec<_> = edges
            .iter()
            .filter(|e| e.0 == along_x && e.1 == c)
            .collect();
        let mut pts: Vec<i32> = on.iter().flat_map(|e| [e.2, e.3]).collect();
        pts.sort();
        pts.dedup();
        let mut current: Option<WallCm> = None;
        for win in pts.windows(2) {
            let (p, q) = (win[0], win[1]);
            let mut rs: Vec<usize> = on
                .iter()
                .filter(|e| e.2 <= p && q <= e.3)
                .map(|e| e.4)
                .collect();
            rs.sort();
            rs.dedup();
            match current.as_mut() {
                Some(w) if w.rooms == rs && w.hi == p && !rs.is_empty() => w.hi = q,
                _ => {
                    if let Some(w) = current.take() {
                        walls.push(w);
                    }
                    if !rs.is_empty() {
                        current = Some(WallCm {
                            along_x,
                            c,
                            lo: p,
                            hi: q,
                            rooms: rs,
                        });
                    }
                }
            }
        }
        if let Some(w) = current.take() {
            walls.push(w);
        }
    }
    walls
}

/// Whether wall end `at` of wall `w` is a corner to be closed by extending the wall by T/2:
/// not when a collinear wall continues there, nor when a perpendicular wall runs through it.
fn extend_end(walls: &[WallCm], w: &WallCm, at: i32) -> bool {
    let collinear = walls.iter().any(|o| {
        o.along_x == w.along_x
            && o.c == w.c
            && (o.lo == at || o.hi == at)
            && !(o.lo == w.lo && o.hi == w.hi)
    });
    if collinear {
        return false;
    }
    let perp: Vec<&WallCm> = walls
        .iter()
        .filter(|o| o.along_x != w.along_x && o.c == at && o.lo <= w.c && w.c <= o.hi)
        .collect();
    let through = perp.iter().any(|o| o.lo < w.c && w.c < o.hi)
        || (perp.iter().any(|o| o.hi == w.c) && perp.iter().any(|o| o.lo == w.c));
    !through
}

fn pose_xy_yaw(x: f64, y: f64, z: f64, yaw: f64) -> Se3 {
    Se3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// Quick conservative test of two boxes via their bounding spheres.
fn spheres_apart(a: &Obb, b: &Obb) -> bool {
    let d = (a.t_world_object.translation.vector - b.t_world_object.translation.vector).norm();
    d > 0.5 * (a.size.norm() + b.size.norm())
}

fn intersects(a: &Obb, b: &Obb) -> bool {
    !spheres_apart(a, b) && intersection_volume(a, b) > 1e-12
}

fn inflate(o: &Obb, mx: f64, my: f64, mz: f64) -> Obb {
    Obb {
        t_world_object: o.t_world_object,
        size: o.size + 2.0 * Vector3::new(mx, my, mz),
    }
}

/// Yaw that turns an object's +y axis to the 2D direction `n`.
fn yaw_facing(n: [f64; 2]) -> f64 {
    (-n[0]).atan2(n[1])
}

struct Placer {
    blockers: Vec<Obb>,
    objects: Vec<(ObjectClass, ObjectModel, Obb, f64, usize)>,
    free: FreeGrid,
    room_min_cells: Vec<usize>,
    passage_cells: Vec<usize>,
}

impl Placer {
    /// The placer of an unfurnished scene: walls and door keep-outs block, free space is the
    /// rooms' interiors (less the body radius) joined by the door passages.
    fn new(rooms: &[Room], doors: &[Door], prims: &[BoxPrim], height: f64) -> Self {
        let t = WALL_THICKNESS_M;
        let interiors: Vec<([f64; 2], [f64; 2])> =
            rooms.iter().map(|r| r.interior(BODY_RADIUS_M)).collect();
        let passages: Vec<Passage> = doors
            .iter()
            .map(|d| {
                let along = d.width / 2.0 - BODY_RADIUS_M;
                let across = t / 2.0 + BODY_RADIUS_M + 0.05;
                let (ex, ey) = if d.along_x {
                    (along, across)
                } else {
                    (across, along)
                };
                Passage {
                    lo: [d.center[0] - ex, d.center[1] - ey],
                    hi: [d.center[0] + ex, d.center[1] + ey],
                }
            })
            .collect();
        let free = FreeGrid::new(&interiors, &passages, GRID_RES_M);
        let mut room_cells = vec![0usize; rooms.len()];
        for &r in &free.room {
            if r >= 0 {
                room_cells[r as usize] += 1;
            }
        }
        let passage_cells: Vec<usize> = doors
            .iter()
            .filter_map(|d| {
                free.cell_of(d.center[0], d.center[1])
                    .map(|(i, j)| j * free.nx + i)
            })
            .collect();
        let mut blockers: Vec<Obb> = prims
            .iter()
            .filter(|p| p.kind == SurfaceKind::Wall)
            .map(BoxPrim::obb)
            .collect();
        for d in doors {
            // Keep-out: the opening and 0.9 m on both sides, full height.
            let (sx, sy) = if d.along_x {
                (d.width + 0.4, 1.8 + t)
            } else {
                (1.8 + t, d.width + 0.4)
            };
            blockers.push(Obb::from_center_size_yaw(
                Vector3::new(d.center[0], d.center[1], height / 2.0),
                Vector3::new(sx, sy, height),
                0.0,
            ));
        }
        Placer {
            blockers,
            objects: Vec::new(),
            free,
            room_min_cells: room_cells.iter().map(|&c| (c / 4).clamp(1, 25)).collect(),
            passage_cells,
        }
    }

    fn collides(&self, obb: &Obb, margin: f64) -> bool {
        let big = inflate(obb, margin, margin, 0.0);
        self.blockers.iter().any(|b| intersects(&big, b))
            || self.objects.iter().any(|o| intersects(&big, &o.2))
    }

    /// Free space stays connected: the largest component touches every room and door passage.
    fn still_connected(&self, grid: &FreeGrid) -> bool {
        let (label, sizes) = grid.components();
        let Some(big) = (0..sizes.len()).max_by_key(|&k| (sizes[k], std::cmp::Reverse(k))) else {
            return false;
        };
        let big = big as i32;
        let mut per_room = vec![0usize; self.room_min_cells.len()];
        for (k, &l) in label.iter().enumerate() {
            if l == big && grid.room[k] >= 0 {
                per_room[grid.room[k] as usize] += 1;
            }
        }
        per_room
            .iter()
            .zip(&self.room_min_cells)
            .all(|(&have, &need)| have >= need)
            && self.passage_cells.iter().all(|&k| label[k] == big)
    }
}

/// A door before it is placed in metres: its wall, centre along the wall, width and height
/// (cm).
#[derive(Debug, Clone, Copy)]
struct DoorSpec {
    wall: usize,
    centre: i32,
    width: i32,
    height: i32,
}

/// A window on a wall: its wall, the point of the wall line it faces, centre height, width,
/// height and its index among the placed objects.
struct WindowSpec {
    wall: usize,
    line: [f64; 2],
    zc: f64,
    width: f64,
    height: f64,
    object: usize,
}

/// Generates the scene of `seed` (deterministic): rooms and their doors from one random stream,
/// then windows and furniture from another, placed in free space that stays connected.
pub fn generate_scene(seed: u64) -> Result<Scene, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(hash_words(&[seed, 0x5ce9e]));
    let n_rooms = match rng.random_range(0..100) {
        0..20 => 1,
        20..50 => 2,
        50..75 => 3,
        _ => 4,
    };
    let h_cm = rng.random_range(250..=300);
    let height = cm(h_cm);
    let (rooms_cm, pairs) = layout_rooms(&mut rng, n_rooms);
    let walls_cm = build_walls(&rooms_cm);
    let (rooms, paints) = make_rooms(&mut rng, &rooms_cm, height);
    let door_specs = place_doors(&mut rng, &walls_cm, pairs, h_cm);
    if rooms.len() > 1 && door_specs.len() < rooms.len() - 1 {
        return Err(SimError::Generate {
            seed,
            message: format!(
                "{} rooms but only {} doors could be placed",
                rooms.len(),
                door_specs.len()
            ),
        });
    }
    let mut prims: Vec<BoxPrim> = Vec::new();
    let walls = build_wall_prims(
        &mut rng,
        &walls_cm,
        &rooms_cm,
        &paints,
        &door_specs,
        height,
        &mut prims,
    );
    let doors = make_doors(&door_specs, &walls_cm);
    build_floors_and_ceilings(&mut rng, &rooms, height, &mut prims);

    let mut placer = Placer::new(&rooms, &doors, &prims, height);
    let mut orng = ChaCha8Rng::seed_from_u64(hash_words(&[seed, 0x0b1ec7]));
    let windows = place_windows(&mut orng, &mut placer, &walls_cm, &rooms_cm, height);
    for (ri, r) in rooms.iter().enumerate() {
        furnish_room(&mut orng, &mut placer, r, ri, height);
    }
    let objects = object_prims(seed, &placer, &mut prims)?;
    let windows = windows
        .into_iter()
        .map(|w| WindowOpening {
            id: w.object as u32 + 1,
            wall: w.wall as u32,
            center: [w.line[0], w.line[1], w.zc],
            width: w.width,
            height: w.height,
        })
        .collect();
    let bvh = Bvh::new(prims.iter().map(BoxPrim::fast).collect());
    Ok(Scene {
        seed,
        ceiling_height: height,
        rooms,
        walls,
        doors,
        windows,
        objects,
        prims,
        bvh,
        free: placer.free,
    })
}

/// The rooms in metres with their kind and lights, and each room's wall paint.
fn make_rooms(
    rng: &mut ChaCha8Rng,
    rooms_cm: &[RoomCm],
    height: f64,
) -> (Vec<Room>, Vec<[f32; 3]>) {
    let kinds = [
        RoomKind::Living,
        RoomKind::Bedroom,
        RoomKind::Dining,
        RoomKind::Office,
    ];
    let mut rooms = Vec::new();
    let mut paints = Vec::new();
    for r in rooms_cm {
        let mut room = Room {
            x0: cm(r.x0),
            y0: cm(r.y0),
            x1: cm(r.x1),
            y1: cm(r.y1),
            kind: kinds[rng.random_range(0..kinds.len())],
            lights: Vec::new(),
        };
        let n_lights = if room.area() > 14.0 { 2 } else { 1 };
        for k in 0..n_lights {
            let (lo, hi) = room.interior(0.6);
            let fx = if n_lights == 1 {
                rng.random_range(0.35..0.65)
            } else {
                (k as f64 + rng.random_range(0.3..0.7)) / 2.0
            };
            let fy = rng.random_range(0.35..0.65);
            let (x, y) = if (hi[0] - lo[0]) > (hi[1] - lo[1]) {
                (lo[0] + fx * (hi[0] - lo[0]), lo[1] + fy * (hi[1] - lo[1]))
            } else {
                (lo[0] + fy * (hi[0] - lo[0]), lo[1] + fx * (hi[1] - lo[1]))
            };
            room.lights.push(Light {
                position: [x as f32, y as f32, (height - 0.25) as f32],
                intensity: rng.random_range(0.9..1.3),
            });
        }
        paints.push(random_color_in(rng, 0.03..0.25, 0.6..0.9));
        rooms.push(room);
    }
    (rooms, paints)
}

/// Doors: one per (parent, child) pair of the layout on their longest shared wall, sometimes one
/// more between rooms that touch by chance; at most one per wall. Pairs without room for a door
/// get none (the caller checks that the rooms stay connected).
fn place_doors(
    rng: &mut ChaCha8Rng,
    walls_cm: &[WallCm],
    pairs: Vec<(usize, usize)>,
    h_cm: i32,
) -> Vec<DoorSpec> {
    let mut doors: Vec<DoorSpec> = Vec::new();
    let mut want = pairs;
    for w in walls_cm {
        if w.rooms.len() == 2 {
            let pair = (w.rooms[0], w.rooms[1]);
            let known = want.iter().any(|&(a, b)| (a.min(b), a.max(b)) == pair);
            if !known && w.hi - w.lo >= 160 && rng.random_bool(0.4) {
                want.push(pair);
            }
        }
    }
    for (a, b) in want {
        let pair = (a.min(b), a.max(b));
        let best = walls_cm
            .iter()
            .enumerate()
            .filter(|(_, w)| w.rooms.len() == 2 && (w.rooms[0], w.rooms[1]) == pair)
            .max_by_key(|(i, w)| (w.hi - w.lo, std::cmp::Reverse(*i)));
        let Some((wi, w)) = best else {
            continue;
        };
        if doors.iter().any(|d| d.wall == wi) {
            continue;
        }
        let width = rng.random_range(9..=11) * 10;
        let margin = 5 + 15 + width / 2;
        let (lo, hi) = (w.lo + margin, w.hi - margin);
        if lo > hi {
            continue;
        }
        let centre = rng.random_range(lo..=hi);
        let dh = rng.random_range(200..=210).min(h_cm - 20);
        doors.push(DoorSpec {
            wall: wi,
            centre,
            width,
            height: dh,
        });
    }
    doors
}

/// The walls, and their boxes into `prims`: each wall in pieces around its door openings,
/// painted on each side in the colour of the room there.
fn build_wall_prims(
    rng: &mut ChaCha8Rng,
    walls_cm: &[WallCm],
    rooms_cm: &[RoomCm],
    paints: &[[f32; 3]],
    doors: &[DoorSpec],
    height: f64,
    prims: &mut Vec<BoxPrim>,
) -> Vec<Wall> {
    let t = WALL_THICKNESS_M;
    let mut walls = Vec::new();
    for (wi, w) in walls_cm.iter().enumerate() {
        let (a, b) = if w.along_x {
            ([cm(w.lo), cm(w.c)], [cm(w.hi), cm(w.c)])
        } else {
            ([cm(w.c), cm(w.lo)], [cm(w.c), cm(w.hi)])
        };
        walls.push(Wall {
            id: wi as u32,
            a,
            b,
            height,
            thickness: t,
            rooms: w.rooms.clone(),
        });
        // Side colours: face 2 (-y local) and face 3 (+y local); see the module doc of texture.
        let room_on = |neg: bool| -> Option<usize> {
            w.rooms.iter().copied().find(|&r| {
                let rc = &rooms_cm[r];
                match (w.along_x, neg) {
                    (true, true) => rc.y1 == w.c,
                    (true, false) => rc.y0 == w.c,
                    (false, true) => rc.x0 == w.c,
                    (false, false) => rc.x1 == w.c,
                }
            })
        };
        let fallback = paints[w.rooms[0]];
        let material = Material::Paint {
            color: room_on(true).map_or(fallback, |r| paints[r]),
            other: room_on(false).map_or(fallback, |r| paints[r]),
            seed: rng.random(),
        };
        let ext = |at: i32| {
            if extend_end(walls_cm, w, at) {
                t / 2.0
            } else {
                0.0
            }
        };
        let (ext_lo, ext_hi) = (ext(w.lo), ext(w.hi));
        let mut doors_here: Vec<&DoorSpec> = doors.iter().filter(|d| d.wall == wi).collect();
        doors_here.sort_by_key(|d| d.centre);
        // Pieces along the wall coordinate u: (u0, u1, z0, z1).
        let mut pieces = Vec::new();
        let mut start = cm(w.lo) - ext_lo;
        for d in doors_here {
            let (d0, d1) = (cm(d.centre - d.width / 2), cm(d.centre + d.width / 2));
            pieces.push((start, d0, 0.0, height));
            pieces.push((d0, d1, cm(d.height), height));
            start = d1;
        }
        pieces.push((start, cm(w.hi) + ext_hi, 0.0, height));
        let yaw = if w.along_x {
            0.0
        } else {
            std::f64::consts::FRAC_PI_2
        };
        for (u0, u1, z0, z1) in pieces {
            if u1 - u0 < 1e-6 || z1 - z0 < 1e-6 {
                continue;
            }
            let um = 0.5 * (u0 + u1);
            let (x, y) = if w.along_x {
                (um, cm(w.c))
            } else {
                (cm(w.c), um)
            };
            prims.push(BoxPrim {
                t_world_box: pose_xy_yaw(x, y, 0.5 * (z0 + z1), yaw),
                half: Vector3::new(0.5 * (u1 - u0), t / 2.0, 0.5 * (z1 - z0)),
                material: material.clone(),
                instance: 0,
                kind: SurfaceKind::Wall,
            });
        }
    }
    walls
}

/// The doors in metres.
fn make_doors(specs: &[DoorSpec], walls_cm: &[WallCm]) -> Vec<Door> {
    specs
        .iter()
        .enumerate()
        .map(|(k, d)| {
            let w = &walls_cm[d.wall];
            let (x, y) = if w.along_x {
                (cm(d.centre), cm(w.c))
            } else {
                (cm(w.c), cm(d.centre))
            };
            Door {
                id: DOOR_ID_BASE + k as u32,
                wall: d.wall as u32,
                center: [x, y, cm(d.height) / 2.0],
                width: cm(d.width),
                height: cm(d.height),
                rooms: [w.rooms[0], w.rooms[1]],
                along_x: w.along_x,
            }
        })
        .collect()
}

/// Each room's floor (tiles or planks) and ceiling slab into `prims`.
fn build_floors_and_ceilings(
    rng: &mut ChaCha8Rng,
    rooms: &[Room],
    height: f64,
    prims: &mut Vec<BoxPrim>,
) {
    for (ri, r) in rooms.iter().enumerate() {
        let (cx, cy) = (0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1));
        let (hx, hy) = (0.5 * (r.x1 - r.x0), 0.5 * (r.y1 - r.y0));
        let floor = if rng.random_bool(0.4) {
            Material::Tiles {
                color: random_color_in(rng, 0.0..0.3, 0.45..0.85),
                grout: [0.3, 0.3, 0.28],
                size: rng.random_range(0.3..0.6),
                seed: rng.random(),
            }
        } else {
            Material::Planks {
                color: random_color_in(rng, 0.4..0.6, 0.35..0.7),
                width: rng.random_range(0.12..0.2),
                length: rng.random_range(0.9..1.8),
                seed: rng.random(),
            }
        };
        prims.push(BoxPrim {
            t_world_box: pose_xy_yaw(cx, cy, -0.05, 0.0),
            half: Vector3::new(hx, hy, 0.05),
            material: floor,
            instance: 0,
            kind: SurfaceKind::Floor,
        });
        prims.push(BoxPrim {
            t_world_box: pose_xy_yaw(cx, cy, height + 0.05, 0.0),
            half: Vector3::new(hx, hy, 0.05),
            material: Material::Ceiling {
                color: [0.9, 0.9, 0.88],
                seed: (ri as u32)
                    .wrapping_mul(7)
                    .wrapping_add(rng.random::<u32>()),
            },
            instance: 0,
            kind: SurfaceKind::Ceiling,
        });
    }
}

/// Windows on exterior walls (up to ten tries each), placed as objects.
fn place_windows(
    orng: &mut ChaCha8Rng,
    placer: &mut Placer,
    walls_cm: &[WallCm],
    rooms_cm: &[RoomCm],
    height: f64,
) -> Vec<WindowSpec> {
    let t = WALL_THICKNESS_M;
    let mut windows = Vec::new();
    for (wi, w) in walls_cm.iter().enumerate() {
        if w.rooms.len() != 1 || w.hi - w.lo < 180 || !orng.random_bool(0.55) {
            continue;
        }
        let room = w.rooms[0];
        let rc = &rooms_cm[room];
        let normal = match (w.along_x, rc.y0 == w.c, rc.x0 == w.c) {
            (true, true, _) => [0.0, 1.0],
            (true, false, _) => [0.0, -1.0],
            (false, _, true) => [1.0, 0.0],
            (false, _, false) => [-1.0, 0.0],
        };
        for _ in 0..10 {
            let model = build_object(ObjectClass::Window, orng);
            let len = cm(w.hi - w.lo);
            let free_len = len - t - 0.4 - model.size.x;
            if free_len <= 0.0 {
                continue;
            }
            let u =
                cm(w.lo) + t / 2.0 + 0.2 + model.size.x / 2.0 + orng.random_range(0.0..free_len);
            let sill = orng.random_range(0.8..1.0);
            let zc = sill - 0.03 + model.size.z / 2.0;
            if zc + model.size.z / 2.0 > height - 0.1 {
                continue;
            }
            let off = t / 2.0 + 0.005 + model.size.y / 2.0;
            let line = if w.along_x {
                [u, cm(w.c)]
            } else {
                [cm(w.c), u]
            };
            let c = [line[0] + normal[0] * off, line[1] + normal[1] * off];
            let yaw = yaw_facing(normal);
            let obb = Obb {
                t_world_object: pose_xy_yaw(c[0], c[1], zc, yaw),
                size: model.size,
            };
            if placer.collides(&obb, 0.002) {
                continue;
            }
            windows.push(WindowSpec {
                wall: wi,
                line,
                zc,
                width: model.size.x,
                height: model.size.z,
                object: placer.objects.len(),
            });
            placer
                .objects
                .push((ObjectClass::Window, model, obb, yaw, room));
            break;
        }
    }
    windows
}

/// The placed objects as scene objects, their parts into `prims` (instance ids from 1).
fn object_prims(
    seed: u64,
    placer: &Placer,
    prims: &mut Vec<BoxPrim>,
) -> Result<Vec<SceneObject>, SimError> {
    let mut objects = Vec::new();
    for (k, (class, model, obb, yaw, room)) in placer.objects.iter().enumerate() {
        let instance = u16::try_from(k + 1).map_err(|_| SimError::Generate {
            seed,
            message: "more than 65535 objects".into(),
        })?;
        let start = prims.len();
        for part in &model.parts {
            let local = Se3::from_parts(
                Translation3::from(part.center),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), part.yaw),
            );
            prims.push(BoxPrim {
                t_world_box: obb.t_world_object * local,
                half: part.half,
                material: part.material.clone(),
                instance,
                kind: SurfaceKind::Object,
            });
        }
        objects.push(SceneObject {
            instance,
            class: *class,
            obb: *obb,
            yaw: *yaw,
            room: *room,
            prims: start..prims.len(),
        });
    }
    Ok(objects)
}

/// Class weights per room kind: (class, weight, stands against a wall).
fn class_menu(kind: RoomKind) -> &'static [(ObjectClass, u32, bool)] {
    use ObjectClass::*;
    match kind {
        RoomKind::Living => &[
            (Sofa, 4, true),
            (Table, 3, false),
            (Chair, 4, false),
            (Lamp, 2, false),
            (Shelf, 3, true),
            (FlowerPot, 3, false),
            (Cabinet, 1, true),
        ],
        RoomKind::Bedroom => &[
            (Bed, 5, true),
            (Dresser, 3, true),
            (Cabinet, 2, true),
            (Lamp, 2, false),
            (Chair, 2, false),
            (FlowerPot, 1, false),
            (Shelf, 1, true),
        ],
        RoomKind::Dining => &[
            (Table, 4, false),
            (Chair, 6, false),
            (Cabinet, 2, true),
            (Shelf, 2, true),
            (FlowerPot, 2, false),
            (Dresser, 1, true),
        ],
        RoomKind::Office => &[
            (Table, 3, false),
            (Chair, 4, false),
            (Shelf, 4, true),
            (Cabinet, 3, true),
            (Lamp, 2, false),
            (FlowerPot, 1, false),
        ],
    }
}

/// One inner side of a room: point on the wall centre line at the side start, direction along
/// the side, inward normal, length.
type RoomSide = ([f64; 2], [f64; 2], [f64; 2], f64);

/// The four inner sides of a room.
fn room_sides(r: &Room) -> [RoomSide; 4] {
    [
        ([r.x0, r.y0], [1.0, 0.0], [0.0, 1.0], r.x1 - r.x0),
        ([r.x0, r.y1], [1.0, 0.0], [0.0, -1.0], r.x1 - r.x0),
        ([r.x0, r.y0], [0.0, 1.0], [1.0, 0.0], r.y1 - r.y0),
        ([r.x1, r.y0], [0.0, 1.0], [-1.0, 0.0], r.y1 - r.y0),
    ]
}

fn furnish_room(rng: &mut ChaCha8Rng, placer: &mut Placer, r: &Room, ri: usize, height: f64) {
    let t = WALL_THICKNESS_M;
    let menu = class_menu(r.kind);
    let total: u32 = menu.iter().map(|m| m.1).sum();
    let target = ((r.area() / 2.2) as usize + rng.random_range(0..3)).clamp(3, 14);
    let mut placed = 0;
    let mut attempts = 0;
    let (ilo, ihi) = r.interior(0.01);
    while placed < target && attempts < target * 6 {
        attempts += 1;
        let mut pick = rng.random_range(0..total);
        let &(class, _, at_wall) = menu
            .iter()
            .find(|m| {
                if pick < m.1 {
                    true
                } else {
                    pick -= m.1;
                    false
                }
            })
            .unwrap_or(&menu[0]);
        let model = build_object(class, rng);
        let s = model.size;
        let tables: Vec<Obb> = placer
            .objects
            .iter()
            .filter(|o| o.0 == ObjectClass::Table && o.4 == ri)
            .map(|o| o.2)
            .collect();
        let mut done = false;
        for _ in 0..12 {
            let (c, yaw) = if at_wall || (class == ObjectClass::Sofa) {
                let (p0, dir, n, len) = room_sides(r)[rng.random_range(0..4)];
                // 4 cm from the wall faces: more than the 3 cm placement margin.
                let free_len = len - t - 0.08 - s.x;
                if free_len <= 0.0 {
                    continue;
                }
                let u = t / 2.0 + 0.04 + s.x / 2.0 + rng.random_range(0.0..free_len);
                let off = t / 2.0 + 0.04 + s.y / 2.0;
                (
                    [
                        p0[0] + dir[0] * u + n[0] * off,
                        p0[1] + dir[1] * u + n[1] * off,
                    ],
                    yaw_facing(n),
                )
            } else if class == ObjectClass::Chair && !tables.is_empty() && rng.random_bool(0.7) {
                let tb = tables[rng.random_range(0..tables.len())];
                let tc = tb.t_world_object.translation.vector;
                let tr = tb.t_world_object.rotation;
                let side = rng.random_range(0..4);
                let gap = rng.random_range(0.05..0.2) + s.y / 2.0;
                let local = match side {
                    0 => Vector3::new(
                        rng.random_range(-0.3..0.3) * tb.size.x,
                        tb.size.y / 2.0 + gap,
                        0.0,
                    ),
                    1 => Vector3::new(
                        rng.random_range(-0.3..0.3) * tb.size.x,
                        -tb.size.y / 2.0 - gap,
                        0.0,
                    ),
                    2 => Vector3::new(tb.size.x / 2.0 + gap, 0.0, 0.0),
                    _ => Vector3::new(-tb.size.x / 2.0 - gap, 0.0, 0.0),
                };
                let w = tc + tr * local;
                let to_table = [tc.x - w.x, tc.y - w.y];
                (
                    [w.x, w.y],
                    yaw_facing(to_table) + rng.random_range(-0.25..0.25),
                )
            } else {
                let m = 0.5 * s.x.hypot(s.y);
                if ihi[0] - ilo[0] <= 2.0 * m || ihi[1] - ilo[1] <= 2.0 * m {
                    continue;
                }
                (
                    [
                        rng.random_range(ilo[0] + m..ihi[0] - m),
                        rng.random_range(ilo[1] + m..ihi[1] - m),
                    ],
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            };
            let obb = Obb {
                t_world_object: pose_xy_yaw(c[0], c[1], s.z / 2.0, yaw),
                size: s,
            };
            if !obb
                .corners()
                .iter()
                .all(|p| p.x >= ilo[0] && p.x <= ihi[0] && p.y >= ilo[1] && p.y <= ihi[1])
                || placer.collides(&obb, 0.03)
            {
                continue;
            }
            let mut grid = placer.free.clone();
            grid.block_footprint(&obb, BODY_RADIUS_M);
            if !placer.still_connected(&grid) {
                continue;
            }
            placer.free = grid;
            placer.objects.push((class, model.clone(), obb, yaw, ri));
            done = true;
            break;
        }
        if done {
            placed += 1;
        }
    }
    // Wall decor: pictures and mirrors.
    let decor = rng.random_range(1..=3) + usize::from(rng.random_bool(0.4));
    for k in 0..decor {
        let class = if k == 0 && rng.random_bool(0.35) {
            ObjectClass::Mirror
        } else {
            ObjectClass::PictureFrame
        };
        let model = build_object(class, rng);
        let s = model.size;
        for _ in 0..15 {
            let (p0, dir, n, len) = room_sides(r)[rng.random_range(0..4)];
            let free_len = len - t - 0.2 - s.x;
            if free_len <= 0.0 {
                continue;
            }
            let u = t / 2.0 + 0.1 + s.x / 2.0 + rng.random_range(0.0..free_len);
            let zc = if class == ObjectClass::Mirror {
                rng.random_range(1.2..1.5)
            } else {
                rng.random_range(1.3..1.7)
            };
            if zc + s.z / 2.0 > height - 0.1 || zc - s.z / 2.0 < 0.3 {
                continue;
            }
            let off = t / 2.0 + 0.005 + s.y / 2.0;
            let c = [
                p0[0] + dir[0] * u + n[0] * off,
                p0[1] + dir[1] * u + n[1] * off,
            ];
            let yaw = yaw_facing(n);
            let obb = Obb {
                t_world_object: pose_xy_yaw(c[0], c[1], zc, yaw),
                size: s,
            };
            if placer.collides(&obb, 0.002) {
                continue;
            }
            placer.objects.push((class, model.clone(), obb, yaw, ri));
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walls_are_shared_and_rooms_connected() {
        for seed in 0..40 {
            let s = generate_scene(seed).unwrap();
            assert!((1..=4).contains(&s.rooms.len()));
            assert!(s.doors.len() + 1 >= s.rooms.len(), "seed {seed}");
            for d in &s.doors {
                assert_eq!(s.walls[d.wall as usize].rooms.len(), 2);
            }
            // No two objects intersect; none intersects a wall piece.
            for (i, a) in s.objects.iter().enumerate() {
                for b in &s.objects[i + 1..] {
                    assert!(intersection_volume(&a.obb, &b.obb) < 1e-12, "seed {seed}");
                }
                for p in s.prims.iter().filter(|p| p.kind == SurfaceKind::Wall) {
                    assert!(
                        intersection_volume(&a.obb, &p.obb()) < 1e-12,
                        "seed {seed} {:?}",
                        a.class
                    );
                }
                // Floor objects stand on the floor.
                if !a.class.hangs_on_wall() {
                    let z0 = a.obb.t_world_object.translation.z - a.obb.size.z / 2.0;
                    assert!(z0.abs() < 1e-9);
                }
            }
            let (_, sizes) = s.free.components();
            assert!(!sizes.is_empty());
        }
    }

    #[test]
    fn same_seed_same_scene() {
        let a = generate_scene(7).unwrap();
        let b = generate_scene(7).unwrap();
        assert_eq!(a.prims.len(), b.prims.len());
        for (p, q) in a.prims.iter().zip(&b.prims) {
            assert_eq!(p.t_world_box, q.t_world_box);
            assert_eq!(p.material, q.material);
        }
    }
}
