//! Egocentric walking trajectories: walks between objects of interest along A* paths on the
//! free-space grid (through doors, never through walls or furniture), pauses with look-at
//! attention, smooth head yaw/pitch/roll motion and head bob at a person's eye height.
//!
//! The walker is simulated at 100 Hz and sampled at the 10 Hz frame rate. Speeds while walking
//! stay in [`MIN_WALK_SPEED`, `MAX_WALK_SPEED`]; starts and stops ramp with a bounded
//! acceleration and are labelled separately.

use egovox_geom::Se3;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::cameras::r_head_device;
use crate::error::SimError;
use crate::noise::{SmoothSignal, hash_words};
use crate::scene::Scene;

/// Lowest speed while walking (m/s).
pub const MIN_WALK_SPEED: f64 = 0.55;
/// Highest speed while walking (m/s).
pub const MAX_WALK_SPEED: f64 = 1.35;
/// Frame period (ns): 10 Hz.
pub const FRAME_PERIOD_NS: i64 = 100_000_000;
/// Timestamp of frame 0 (ns, device clock).
pub const FIRST_FRAME_NS: i64 = 1_000_000_000;

const SIM_DT: f64 = 0.01;
const ACCEL: f64 = 1.2;

/// What the walker is doing at a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionPhase {
    /// Standing (looking around or at an object).
    Pause,
    /// Speeding up from a stop.
    Accelerate,
    /// Walking at cruise speed.
    Walk,
    /// Slowing down to a stop.
    Decelerate,
}

/// One frame-rate sample of the trajectory.
#[derive(Debug, Clone)]
pub struct TrajectorySample {
    /// Frame timestamp (ns).
    pub t_ns: i64,
    /// Device pose (the left SLAM camera frame) in the world.
    pub t_world_device: Se3,
    /// Motion phase.
    pub phase: MotionPhase,
    /// Instance the walker attends to, if any.
    pub attention: Option<u16>,
}

/// A whole trajectory at the frame rate.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// Samples, frame i = sample i.
    pub samples: Vec<TrajectorySample>,
    /// Eye height of this walker (m), before head bob.
    pub eye_height: f64,
}

enum Activity {
    Walk {
        path: Vec<[f64; 2]>,
        arc: Vec<f64>,
        speed: f64,
        target: Option<u16>,
    },
    Pause {
        seconds: f64,
        target: Option<u16>,
    },
}

fn wrap(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

fn point_at(path: &[[f64; 2]], arc: &[f64], s: f64) -> [f64; 2] {
    let s = s.clamp(0.0, *arc.last().unwrap_or(&0.0));
    let k = arc
        .partition_point(|&a| a <= s)
        .clamp(1, path.len().max(2) - 1);
    if path.len() < 2 {
        return path.first().copied().unwrap_or([0.0, 0.0]);
    }
    let (a, b) = (path[k - 1], path[k]);
    let seg = (arc[k] - arc[k - 1]).max(1e-12);
    let t = ((s - arc[k - 1]) / seg).clamp(0.0, 1.0);
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
}

fn arc_lengths(path: &[[f64; 2]]) -> Vec<f64> {
    let mut arc = vec![0.0];
    for w in path.windows(2) {
        let d = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        arc.push(arc.last().copied().unwrap_or(0.0) + d);
    }
    arc
}

/// A* cells -> string-pulled polyline -> 5 cm samples -> smoothed corners (kept only where the
/// smoothed path stays in free space).
fn plan_path(scene: &Scene, from: [f64; 2], to_cell: usize) -> Option<Vec<[f64; 2]>> {
    let g = &scene.free;
    let (fi, fj) = g.cell_of(from[0], from[1])?;
    let cells = g.astar(fj * g.nx + fi, to_cell)?;
    let pts: Vec<[f64; 2]> = std::iter::once(from)
        .chain(cells.iter().skip(1).map(|&k| g.center(k % g.nx, k / g.nx)))
        .collect();
    let mut pulled = vec![pts[0]];
    let mut i = 0;
    while i + 1 < pts.len() {
        let mut j = pts.len() - 1;
        while j > i + 1 && !g.line_free(pts[i], pts[j]) {
            j -= 1;
        }
        pulled.push(pts[j]);
        i = j;
    }
    let mut dense = vec![pulled[0]];
    for w in pulled.windows(2) {
        let d = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        let n = (d / 0.05).ceil().max(1.0) as usize;
        for s in 1..=n {
            let t = s as f64 / n as f64;
            dense.push([
                w[0][0] + (w[1][0] - w[0][0]) * t,
                w[0][1] + (w[1][1] - w[0][1]) * t,
            ]);
        }
    }
    let mut smooth = dense.clone();
    for _ in 0..3 {
        let prev = smooth.clone();
        let last = prev.len().saturating_sub(1);
        for (k, out) in smooth.iter_mut().enumerate().take(last).skip(1) {
            let window = &prev[k.saturating_sub(4)..=(k + 4).min(last)];
            let n = window.len() as f64;
            let sx: f64 = window.iter().map(|p| p[0]).sum();
            let sy: f64 = window.iter().map(|p| p[1]).sum();
            *out = [sx / n, sy / n];
        }
    }
    if smooth.iter().all(|p| g.is_free_at(p[0], p[1])) {
        Some(smooth)
    } else {
        Some(dense)
    }
}

/// Generates the walker's trajectory of `seconds` through `scene` (deterministic in `seed`).
pub fn generate_trajectory(scene: &Scene, seconds: f64, seed: u64) -> Result<Trajectory, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(hash_words(&[seed, 0x7a1c]));
    let g = &scene.free;
    let (label, sizes) = g.components();
    let Some(main) = (0..sizes.len()).max_by_key(|&k| (sizes[k], std::cmp::Reverse(k))) else {
        return Err(SimError::Generate {
            seed,
            message: "no walkable free space".into(),
        });
    };
    let cells: Vec<usize> = (0..label.len())
        .filter(|&k| label[k] == main as i32)
        .collect();
    let eye_height = rng.random_range(1.56..1.72);
    let bob_freq = rng.random_range(1.7..2.1);
    let yaw_noise = SmoothSignal::new(&mut rng, 3, 0.05, 0.35, 0.35);
    let pitch_noise = SmoothSignal::new(&mut rng, 3, 0.05, 0.4, 0.12);
    let roll_noise = SmoothSignal::new(&mut rng, 2, 0.05, 0.3, 0.05);
    let speed_noise = SmoothSignal::new(&mut rng, 2, 0.05, 0.2, 0.08);

    let start = cells[rng.random_range(0..cells.len())];
    let mut pos = g.center(start % g.nx, start / g.nx);
    let mut body_yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let mut gaze_yaw = body_yaw;
    let mut gaze_pitch = -0.2;

    let n_frames = (seconds * 10.0).round().max(1.0) as usize;
    let mut samples = Vec::with_capacity(n_frames);
    let r_hd = r_head_device();
    let mut t = 0.0f64;
    let mut step: u64 = 0;
    let mut current = pos;
    // Begin with a short look around.
    let mut queue: Vec<Activity> = vec![Activity::Pause {
        seconds: rng.random_range(0.3..1.0),
        target: None,
    }];
    let object_centre = |inst: u16| -> Option<[f64; 3]> {
        scene.object(inst).map(|o| {
            let c = o.obb.t_world_object.translation.vector;
            [c.x, c.y, c.z]
        })
    };
    let mut plan_failures = 0;
    while samples.len() < n_frames {
        if queue.is_empty() {
            // Next goal: an object (often in another room) and a standing spot near it.
            let here_room = scene.room_at(current[0], current[1]);
            let objs = &scene.objects;
            let target = if objs.is_empty() || rng.random_bool(0.15) {
                None
            } else {
                let other: Vec<usize> = (0..objs.len())
                    .filter(|&k| Some(objs[k].room) != here_room)
                    .collect();
                let k = if !other.is_empty() && rng.random_bool(0.4) {
                    other[rng.random_range(0..other.len())]
                } else {
                    rng.random_range(0..objs.len())
                };
                Some(k)
            };
            let mut goal = None;
            for _ in 0..60 {
                let c = cells[rng.random_range(0..cells.len())];
                let p = g.center(c % g.nx, c / g.nx);
                let ok = match target {
                    None => true,
                    Some(k) => {
                        let o = &objs[k];
                        let oc = o.obb.t_world_object.translation.vector;
                        let r = 0.5 * o.obb.size.x.max(o.obb.size.y);
                        let d = (p[0] - oc.x).hypot(p[1] - oc.y);
                        d > 0.6 + r && d < 2.0 + r
                    }
                };
                let far = (p[0] - current[0]).hypot(p[1] - current[1]) > 1.0;
                if ok && far {
                    goal = Some(c);
                    break;
                }
            }
            let Some(goal) = goal else {
                plan_failures += 1;
                queue.push(Activity::Pause {
                    seconds: 1.0,
                    target: None,
                });
                if plan_failures > 1000 {
                    return Err(SimError::Generate {
                        seed,
                        message: "cannot find walking goals".into(),
                    });
                }
                continue;
            };
            let instance = target.map(|k| objs[k].instance);
            if let Some(path) = plan_path(scene, current, goal) {
                let arc = arc_lengths(&path);
                if let Some(&end) = path.last() {
                    current = end;
                }
                queue.push(Activity::Pause {
                    seconds: rng.random_range(0.8..3.0),
                    target: instance,
                });
                queue.push(Activity::Walk {
                    path,
                    arc,
                    speed: rng.random_range(0.7..1.25),
                    target: instance,
                });
            } else {
                plan_failures += 1;
                queue.push(Activity::Pause {
                    seconds: 0.5,
                    target: None,
                });
            }
            continue;
        }
        // Activities are pushed in reverse order (pause after walk).
        let Some(activity) = queue.pop() else {
            continue;
        };
        let mut a_t = 0.0;
        let mut s = 0.0;
        let mut v = 0.0;
        let (duration_hint, target) = match &activity {
            Activity::Pause { seconds, target } => (*seconds, *target),
            Activity::Walk { target, .. } => (f64::INFINITY, *target),
        };
        let glance = rng.random_range(-0.8..0.8);
        loop {
            let mut phase = MotionPhase::Pause;
            let mut heading = body_yaw;
            let finished = match &activity {
                Activity::Pause { .. } => a_t >= duration_hint,
                Activity::Walk {
                    path, arc, speed, ..
                } => {
                    let total = *arc.last().unwrap_or(&0.0);
                    let cruise = (speed + speed_noise.at(t)).clamp(MIN_WALK_SPEED, MAX_WALK_SPEED);
                    let remaining = (total - s).max(0.0);
                    let ramp_up = v + ACCEL * SIM_DT;
                    let ramp_down = (2.0 * ACCEL * remaining).sqrt();
                    let nv = cruise.min(ramp_up).min(ramp_down);
                    phase = if nv >= cruise - 1e-12 {
                        MotionPhase::Walk
                    } else if ramp_down < ramp_up {
                        MotionPhase::Decelerate
                    } else {
                        MotionPhase::Accelerate
                    };
                    v = nv;
                    s = (s + v * SIM_DT).min(total);
                    pos = point_at(path, arc, s);
                    let ahead = point_at(path, arc, s + 0.4);
                    if (ahead[0] - pos[0]).hypot(ahead[1] - pos[1]) > 0.05 {
                        heading = (ahead[1] - pos[1]).atan2(ahead[0] - pos[0]);
                    }
                    remaining <= 1e-9 || (total - s) <= 1e-6 && v < 0.05
                }
            };
            if finished {
                break;
            }
            // Body turns toward the heading; gaze toward heading or attention target.
            body_yaw +=
                (wrap(heading - body_yaw) * 3.0 * SIM_DT).clamp(-2.5 * SIM_DT, 2.5 * SIM_DT);
            let mut want_yaw = body_yaw;
            let mut want_pitch = -0.2;
            if let Some(c) = target.and_then(object_centre) {
                let (dx, dy) = (c[0] - pos[0], c[1] - pos[1]);
                let dist = dx.hypot(dy);
                let look_yaw = dy.atan2(dx);
                let look_pitch = (c[2] - eye_height).atan2(dist.max(0.3)).clamp(-0.9, 0.4);
                let w = if phase == MotionPhase::Pause {
                    1.0
                } else if dist < 3.0 && wrap(look_yaw - body_yaw).abs() < 1.2 {
                    0.7 * ((3.0 - dist) / 1.5).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                want_yaw = body_yaw + w * wrap(look_yaw - body_yaw);
                want_pitch = -0.2 + w * (look_pitch + 0.2);
            } else if phase == MotionPhase::Pause {
                want_yaw = body_yaw + glance;
            }
            gaze_yaw +=
                (wrap(want_yaw - gaze_yaw) * 4.0 * SIM_DT).clamp(-2.0 * SIM_DT, 2.0 * SIM_DT);
            gaze_pitch +=
                ((want_pitch - gaze_pitch) * 4.0 * SIM_DT).clamp(-1.5 * SIM_DT, 1.5 * SIM_DT);

            // Sample a frame when its time is reached.
            let frame_t = samples.len() as f64 * 0.1;
            if t + 1e-9 >= frame_t && samples.len() < n_frames {
                let walking_scale = if phase == MotionPhase::Pause {
                    0.6
                } else {
                    1.0
                };
                let yaw = gaze_yaw + walking_scale * yaw_noise.at(t);
                let pitch = gaze_pitch + pitch_noise.at(t);
                let roll = roll_noise.at(t);
                let bob = 0.01 * (std::f64::consts::TAU * bob_freq * t).sin() * (v / 1.0).min(1.0);
                let r_world_head = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                    * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -pitch)
                    * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
                let t_world_device = Se3::from_parts(
                    Translation3::new(pos[0], pos[1], eye_height + bob),
                    r_world_head * r_hd,
                );
                samples.push(TrajectorySample {
                    t_ns: FIRST_FRAME_NS + samples.len() as i64 * FRAME_PERIOD_NS,
                    t_world_device,
                    phase,
                    attention: target,
                });
            }
            step += 1;
            t = step as f64 * SIM_DT;
            a_t += SIM_DT;
            if samples.len() >= n_frames {
                break;
            }
        }
        if samples.len() >= n_frames {
            break;
        }
    }
    Ok(Trajectory {
        samples,
        eye_height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::generate_scene;

    #[test]
    fn walks_stay_in_free_space_at_walking_speed() {
        for seed in [1u64, 2, 3] {
            let scene = generate_scene(seed).unwrap();
            let traj = generate_trajectory(&scene, 40.0, seed).unwrap();
            assert_eq!(traj.samples.len(), 400);
            let mut walking = 0;
            for w in traj.samples.windows(2) {
                let (a, b) = (&w[0], &w[1]);
                let pa = a.t_world_device.translation.vector;
                let pb = b.t_world_device.translation.vector;
                assert!(scene.free.is_free_at(pa.x, pa.y), "seed {seed}");
                assert!((1.5..=1.8).contains(&pa.z));
                if a.phase == MotionPhase::Walk && b.phase == MotionPhase::Walk {
                    let v = (pb.x - pa.x).hypot(pb.y - pa.y) / 0.1;
                    assert!((0.5..=1.4).contains(&v), "seed {seed} speed {v}");
                    walking += 1;
                }
            }
            assert!(walking > 50, "seed {seed}: {walking} walking steps");
        }
    }
}
