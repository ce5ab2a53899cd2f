//! `ecofusion profile`: measures every stem and branch of a pack on this
//! host and writes a `host` energy profile (`energy-host.json` beside the
//! manifest).
//!
//! Each model runs `warmup` times, then `runs` timed times; the latency is
//! the median, the energy latency × the platform power (given on the command
//! line; default 45.4 W, the PX2 figure the paper used). Stems run on
//! deterministic pseudo-random frames of their native input shape; branches
//! on the features those stems produce, so their proposal and RoI stages see
//! feature maps like real ones. Lidar rasterisation is not part of the
//! stems' figures.

use crate::pack::{HOST_PROFILE_FILE, ModelPack, PackSessions};
use ecofusion_types::Branch;
use ecofusion_types::manifest::{Cost, EnergyProfile, StemKind};
use ort::session::{Session, SessionInputValue};
use ort::value::TensorRef;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How to profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileOptions {
    /// Untimed runs first.
    pub warmup: usize,
    /// Timed runs; the median is kept.
    pub runs: usize,
    /// Platform power under load, watts.
    pub platform_power_w: f64,
}

impl Default for ProfileOptions {
    /// 5 warm-up runs, 30 timed, 45.4 W.
    fn default() -> Self {
        Self { warmup: 5, runs: 30, platform_power_w: 45.4 }
    }
}

/// Profiling failed.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// A model failed to run.
    #[error("{model}: {message}")]
    Run {
        /// Which model.
        model: String,
        /// ONNX Runtime's message.
        message: String,
    },
    /// Bad options.
    #[error("{0}")]
    Options(String),
    /// The profile could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// The median of `v` (sorted in place).
///
/// ```
/// let mut v = vec![3.0, 1.0, 2.0, 10.0];
/// assert_eq!(ecofusion_service::energy::profile::median(&mut v), 2.5);
/// ```
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// A feature tensor copied out of a run: shape and data.
type OwnedFeature = (Vec<usize>, Vec<f32>);

fn time_runs(
    model: &str,
    session: &mut Session,
    inputs: &[(String, Vec<usize>, Vec<f32>)],
    u8_input: Option<(&[usize], &[u8])>,
    opts: &ProfileOptions,
) -> Result<(f64, Option<OwnedFeature>), ProfileError> {
    let err = |e: ort::Error| ProfileError::Run { model: model.into(), message: e.to_string() };
    let mut times = Vec::with_capacity(opts.runs);
    let mut first_out = None;
    for k in 0..opts.warmup + opts.runs {
        let t = Instant::now();
        let outputs = if let Some((shape, bytes)) = u8_input {
            session.run(ort::inputs![TensorRef::from_array_view((shape.to_vec(), bytes)).map_err(err)?]).map_err(err)?
        } else {
            let mut v: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::new();
            for (name, shape, data) in inputs {
                v.push((
                    Cow::Borrowed(name.as_str()),
                    TensorRef::from_array_view((shape.clone(), &data[..])).map_err(err)?.into(),
                ));
            }
            session.run(v).map_err(err)?
        };
        let dt = t.elapsed().as_secs_f64() * 1e3;
        if k == 0 && u8_input.is_some() {
            let (s, d) = outputs[0].try_extract_tensor::<f32>().map_err(err)?;
            first_out = Some((s.iter().map(|&x| x.max(0) as usize).collect(), d.to_vec()));
        }
        if k >= opts.warmup {
            times.push(dt);
        }
    }
    Ok((median(&mut times), first_out))
}

/// Latency rounded to 0.1 µs, energy to 0.1 µJ (what the clock resolves).
fn cost(ms: f64, opts: &ProfileOptions) -> Cost {
    let latency_ms = (ms * 1e4).round() / 1e4;
    Cost { latency_ms, energy_j: (latency_ms * 1e-3 * opts.platform_power_w * 1e7).round() / 1e7 }
}

/// Measures every stem and branch of `pack` (opened as `sessions`).
#[tracing::instrument(name = "profile", skip_all, fields(pack = %pack.dir().display(), runs = opts.runs))]
pub fn profile_pack(
    pack: &ModelPack,
    sessions: &mut PackSessions,
    opts: &ProfileOptions,
) -> Result<EnergyProfile, ProfileError> {
    if opts.runs == 0 || opts.platform_power_w.is_nan() || opts.platform_power_w <= 0.0 {
        return Err(ProfileError::Options(format!(
            "need runs >= 1 and a positive platform power, got runs {} and {} W",
            opts.runs, opts.platform_power_w
        )));
    }
    let m = pack.manifest();
    let mut stems = BTreeMap::new();
    let mut feats: BTreeMap<StemKind, (Vec<usize>, Vec<f32>)> = BTreeMap::new();
    for spec in &m.stems {
        let shape: Vec<usize> = spec.input.shape.iter().map(|&d| d.max(1) as usize).collect();
        let len: usize = shape.iter().product();
        let mut x = 0x2545_f491_u32;
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x >> 24) as u8
            })
            .collect();
        let session = sessions.stems.get_mut(&spec.kind).expect("pack opened every stem");
        let name = format!("stem {:?} ({})", spec.kind, spec.file);
        let (ms, out) = time_runs(&name, session, &[], Some((&shape, &bytes)), opts)?;
        tracing::info!(stem = ?spec.kind, median_ms = ms, "profiled");
        stems.insert(spec.kind, cost(ms, opts));
        if let Some(o) = out {
            feats.insert(spec.kind, o);
        }
    }
    let mut branches = BTreeMap::new();
    for b in Branch::ALL {
        let spec = &m.branches[b.index()];
        let inputs: Vec<(String, Vec<usize>, Vec<f32>)> = spec
            .inputs
            .iter()
            .map(|i| {
                let (s, d) = feats.get(&i.stem).cloned().unwrap_or_default();
                (i.tensor.name.clone(), s, d)
            })
            .collect();
        let name = format!("branch {b} ({})", spec.file);
        let (ms, _) = time_runs(&name, sessions.branch(b), &inputs, None, opts)?;
        tracing::info!(branch = %b, median_ms = ms, "profiled");
        branches.insert(b, cost(ms, opts));
    }
    Ok(EnergyProfile {
        platform_power_w: opts.platform_power_w,
        stems,
        branches,
        source: format!(
            "ecofusion profile: median of {} runs after {} warm-up, {} threads, energy = latency x {} W",
            opts.runs,
            opts.warmup,
            std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            opts.platform_power_w
        ),
    })
}

/// Writes `profile` to `dir/energy-host.json` (pretty JSON); returns the path.
pub fn write_host_profile(dir: &Path, profile: &EnergyProfile) -> Result<PathBuf, ProfileError> {
    let path = dir.join(HOST_PROFILE_FILE);
    let text = serde_json::to_string_pretty(profile).expect("profile serialises") + "\n";
    std::fs::write(&path, text).map_err(|source| ProfileError::Write { path: path.clone(), source })?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_the_tiny_pack_and_the_pipeline_reads_it_back() {
        let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack");
        let dir = ecofusion_testkit::ScratchDir::new("profile-test");
        ecofusion_testkit::copy_tree(&src, dir.path());
        let pack = ModelPack::load(&dir).unwrap();
        let rt = crate::runtime::try_default().expect("ONNX Runtime");
        let mut s = pack.open(rt).unwrap();
        let opts = ProfileOptions { warmup: 1, runs: 5, platform_power_w: 30.0 };
        let p = profile_pack(&pack, &mut s, &opts).unwrap();
        assert_eq!(p.stems.len(), 4);
        assert_eq!(p.branches.len(), 7);
        for c in p.stems.values().chain(p.branches.values()) {
            assert!(c.latency_ms > 0.0 && c.latency_ms < 1000.0, "{c:?}");
            assert!((c.energy_j - c.latency_ms * 0.03).abs() < 1e-7);
        }
        // The radar stem reads 1152x1152 bytes, the lidar forward stem 376x672: radar takes longer.
        assert!(p.stems[&StemKind::Radar].latency_ms > p.stems[&StemKind::LidarForward].latency_ms);
        write_host_profile(dir.path(), &p).unwrap();
        let again = ModelPack::load(&dir).unwrap();
        let back = again.energy_profile("host").unwrap();
        assert_eq!(back.source, p.source);
        for (k, c) in &p.stems {
            assert!((back.stems[k].latency_ms - c.latency_ms).abs() < 1e-9);
        }
        for (k, c) in &p.branches {
            assert!((back.branches[k].energy_j - c.energy_j).abs() < 1e-12);
        }
        assert!(profile_pack(&pack, &mut s, &ProfileOptions { runs: 0, ..opts }).is_err());
    }
}
