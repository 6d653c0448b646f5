//! `egovox sim`: writes synthetic ASE-layout scene folders with egovox-sim.
//!
//! * `egovox sim --split train|val --count N --out DIR [--start K]` writes `DIR/scene_{seed}`
//!   for the split's seeds `lo+K .. lo+K+N` (train 1000..=499999, val 500000..=999999;
//!   seeds 0..=999 are kept for demos and documentation).
//! * `egovox sim --seed N --seconds S --out DIR` writes one scene into `DIR` itself.
//!
//! Seeds >= 1,000,000 are reserved for held-out evaluation: never produced by `--split`, and
//! by `--seed` only together with `--held-out`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use egovox_sim::{HELD_OUT_FIRST_SEED, SimConfig, Split};

/// Which split `--split` names.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitArg {
    /// Training scenes, seeds 1000..=499999 (0..=999 are for demos and documentation).
    Train,
    /// Validation scenes, seeds 500000..=999999.
    Val,
}

/// Flags of `egovox sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Output folder: the scene folder itself with --seed, the parent of scene_{seed} with --split.
    #[arg(long)]
    pub out: PathBuf,
    /// Generate scenes of a split (needs --count).
    #[arg(long, value_enum, requires = "count", conflicts_with = "seed")]
    pub split: Option<SplitArg>,
    /// Number of scenes to generate with --split.
    #[arg(long, requires = "split")]
    pub count: Option<u64>,
    /// Index of the first scene within the split (to extend a data set later).
    #[arg(long, default_value_t = 0)]
    pub start: u64,
    /// Generate the one scene with this seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Length of each sequence in seconds (10 frames per second).
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// Allow a --seed in the held-out evaluation range (>= 1000000).
    #[arg(long)]
    pub held_out: bool,
    /// Worker threads (default: all cores); the output does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// With --split: skip scenes whose folder already has sim_metadata.json (resume a run).
    #[arg(long)]
    pub skip_existing: bool,
    /// Also write top_down.png (floor plan, boxes, trajectory, points) into each scene folder.
    #[arg(long)]
    pub top_down: bool,
}

fn config(args: &SimArgs, seed: u64, allow_held_out: bool) -> SimConfig {
    let mut cfg = SimConfig::new(seed, args.seconds);
    if let Some(t) = args.threads {
        cfg.threads = t;
    }
    cfg.allow_held_out = allow_held_out;
    cfg
}

fn one(
    args: &SimArgs,
    seed: u64,
    dir: &std::path::Path,
    allow_held_out: bool,
) -> anyhow::Result<()> {
    // The library logs one INFO line per scene (rooms, objects, frames, points, frames/s).
    egovox_sim::simulate(&config(args, seed, allow_held_out), dir)
        .with_context(|| format!("simulating scene {seed}"))?;
    if args.top_down {
        egovox_sim::render_top_down(dir, &dir.join("top_down.png"))
            .with_context(|| format!("drawing the floor plan of scene {seed}"))?;
    }
    Ok(())
}

/// Runs `egovox sim`.
pub fn run(args: SimArgs) -> anyhow::Result<()> {
    match (args.split, args.seed) {
        (Some(_), None) if args.held_out => {
            bail!("--held-out only goes with --seed: split scenes never use held-out seeds")
        }
        (None, Some(_)) if args.start != 0 => bail!("--start only goes with --split"),
        (Some(split), None) => {
            let split = match split {
                SplitArg::Train => Split::Train,
                SplitArg::Val => Split::Val,
            };
            let count = args.count.context("--split needs --count")?;
            let seeds = split.seeds(args.start, count)?;
            for seed in seeds {
                // The split ranges end below the held-out range; this guards against a change there.
                if seed >= HELD_OUT_FIRST_SEED {
                    bail!(
                        "seed {seed} of split {} is reserved for held-out evaluation",
                        split.name()
                    );
                }
                let dir = args.out.join(format!("scene_{seed}"));
                if args.skip_existing && dir.join("sim_metadata.json").is_file() {
                    tracing::info!(seed, "scene exists, skipped");
                    continue;
                }
                one(&args, seed, &dir, false)?;
            }
            Ok(())
        }
        (None, Some(seed)) => one(&args, seed, &args.out, args.held_out),
        _ => bail!("give either --split train|val --count N, or --seed N"),
    }
}
