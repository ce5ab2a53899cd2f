//! `ecofusion-sim`: writes RADIATE-format sequences from the synthetic world.
//!
//! ```text
//! ecofusion-sim generate --scene fog --seconds 10 --seed 1 --out data/fog_1_0
//! ecofusion-sim dataset --out data --sequences-per-scene 3 --seconds 10 --seed 7
//! ecofusion-sim contact-sheet --out docs/contact-sheet.png [--data data]
//! ecofusion-sim inspect --seq data/fog_1_0
//! ecofusion-sim model-version
//! ```

use clap::{Parser, Subcommand};
use ecofusion_drivers::sim::{self, SimConfig};
use ecofusion_types::SceneKind;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "ecofusion-sim", about = "Synthetic multimodal driving world in the RADIATE layout")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Worker threads (the output does not depend on it).
    #[arg(long, global = true, default_value_t = 2)]
    threads: usize,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write one sequence.
    Generate {
        /// Scene kind: city, fog, junction, motorway, night, rain, rural, snow.
        #[arg(long)]
        scene: SceneKind,
        /// Duration in seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Sequence folder to write.
        #[arg(long)]
        out: PathBuf,
        /// `meta.json` name (default: the folder name).
        #[arg(long)]
        name: Option<String>,
        /// `meta.json` set.
        #[arg(long, default_value = "test")]
        set: String,
        /// Sensors to write, comma separated (default: all four).
        #[arg(long, value_delimiter = ',')]
        sensors: Option<Vec<ecofusion_types::Sensor>>,
    },
    /// Write a train/test split over all eight scene kinds: DIR/<kind>_<i>_0.
    Dataset {
        /// Dataset folder.
        #[arg(long)]
        out: PathBuf,
        /// Sequences per scene kind (the last of two or more is `test`).
        #[arg(long, default_value_t = 3)]
        sequences_per_scene: usize,
        /// Duration of each sequence in seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Base seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Print what the RADIATE reader reads from a sequence, as JSON (frame
    /// lists, timestamps, sync, radar objects, camera boxes).
    Inspect {
        /// Sequence folder.
        #[arg(long)]
        seq: PathBuf,
    },
    /// Print the world model's version as JSON (`{"model_version": N}`), the
    /// value every sequence's `meta.json` records as `simulator_model_version`.
    ModelVersion,
    /// Write the contact sheet (one frame of every sensor for every scene kind).
    ContactSheet {
        /// PNG to write.
        #[arg(long)]
        out: PathBuf,
        /// Take frames from this dataset instead of rendering fresh scenes.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Seed of the fresh scenes.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Generate { scene, seconds, seed, out, name, set, sensors } => {
            let mut cfg = SimConfig::new(scene, seconds, seed);
            if let Some(s) = sensors {
                cfg.sensors = s;
            }
            cfg.threads = cli.threads;
            cfg.set = set;
            cfg.name = name.unwrap_or_else(|| {
                out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or(cfg.name.clone())
            });
            sim::generate(&cfg, &out).map(|s| {
                println!(
                    "{}: {:?} frames (camera_left, camera_right, lidar, radar), {} tracks",
                    s.dir.display(),
                    s.frames,
                    s.tracks
                )
            })
        }
        Cmd::Dataset { out, sequences_per_scene, seconds, seed } => {
            sim::generate_dataset(&out, sequences_per_scene, seconds, seed, cli.threads)
                .map(|all| println!("{} sequences written under {}", all.len(), out.display()))
        }
        Cmd::Inspect { seq } => ecofusion_radiate::Sequence::open(&seq)
            .map(|s| println!("{}", s.summary_json()))
            .map_err(sim::SimError::from),
        Cmd::ModelVersion => {
            println!("{}", serde_json::json!({ "model_version": sim::MODEL_VERSION }));
            Ok(())
        }
        Cmd::ContactSheet { out, data, seed } => match data {
            Some(d) => sim::contact::contact_sheet_from_data(&d, &out),
            None => sim::contact::contact_sheet_fresh(&out, seed),
        }
        .map(|()| println!("wrote {}", out.display())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ecofusion-sim: {e}");
            ExitCode::FAILURE
        }
    }
}
