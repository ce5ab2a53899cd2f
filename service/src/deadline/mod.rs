//! The cycle deadline: a watchdog thread that terminates the cycle's
//! in-flight ONNX Runtime runs when the deadline passes
//! (`RunOptions::terminate`, which stops a run between kernels).
//!
//! Each cycle gets a fresh [`RunOptions`] (the terminate flag stays set once
//! raised), armed with the cycle's deadline; every run of the cycle passes
//! it. Dropping the [`CycleGuard`] disarms the watchdog. Whether it fired is
//! [`CycleGuard::fired`]: the pipeline then fuses what finished, flags the
//! frame late and names the stage that overran.

use ort::session::RunOptions;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

#[derive(Default)]
struct State {
    /// Arm generation, deadline, run options, fired flag.
    armed: Option<(u64, Instant, Arc<RunOptions>, Arc<AtomicBool>)>,
    generation: u64,
    shutdown: bool,
}

struct Shared {
    state: Mutex<State>,
    cv: Condvar,
}

/// The watchdog thread. One per pipeline.
pub struct Watchdog {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Watchdog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Watchdog").finish_non_exhaustive()
    }
}

/// Setting up a cycle failed (ONNX Runtime could not create run options, or
/// the watchdog thread is gone).
#[derive(Debug, thiserror::Error)]
pub enum DeadlineError {
    /// ONNX Runtime error.
    #[error("run options: {0}")]
    Ort(String),
    /// The thread could not be started.
    #[error("watchdog thread: {0}")]
    Spawn(std::io::Error),
}

impl Watchdog {
    /// Starts the watchdog thread. ONNX Runtime must be initialised first
    /// ([`crate::runtime::Runtime::get_or_init`]).
    pub fn spawn() -> Result<Self, DeadlineError> {
        let shared = Arc::new(Shared { state: Mutex::new(State::default()), cv: Condvar::new() });
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name("ecofusion-deadline".into())
            .spawn(move || watch(&s))
            .map_err(DeadlineError::Spawn)?;
        Ok(Watchdog { shared, thread: Some(thread) })
    }

    /// Arms the watchdog for one cycle ending at `deadline` with fresh run options.
    pub fn arm(&self, deadline: Instant) -> Result<CycleGuard, DeadlineError> {
        let ro = Arc::new(RunOptions::new().map_err(|e| DeadlineError::Ort(e.to_string()))?);
        let fired = Arc::new(AtomicBool::new(false));
        let mut st = self.shared.state.lock().unwrap_or_else(|p| p.into_inner());
        st.generation += 1;
        let generation = st.generation;
        st.armed = Some((generation, deadline, ro.clone(), fired.clone()));
        drop(st);
        self.shared.cv.notify_all();
        Ok(CycleGuard { shared: self.shared.clone(), generation, run_options: ro, fired, deadline })
    }
}

fn disarm(shared: &Shared, generation: u64) {
    let mut st = shared.state.lock().unwrap_or_else(|p| p.into_inner());
    if st.armed.as_ref().is_some_and(|a| a.0 == generation) {
        st.armed = None;
    }
    drop(st);
    shared.cv.notify_all();
}

fn watch(s: &Shared) {
    let mut st = s.state.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        if st.shutdown {
            return;
        }
        match &st.armed {
            None => st = s.cv.wait(st).unwrap_or_else(|p| p.into_inner()),
            Some((_, deadline, ro, fired)) => {
                let now = Instant::now();
                if now >= *deadline {
                    if let Err(e) = ro.terminate() {
                        tracing::error!(error = %e, "deadline reached but terminate failed");
                    }
                    fired.store(true, Ordering::SeqCst);
                    st.armed = None;
                } else {
                    let wait = *deadline - now;
                    st = s.cv.wait_timeout(st, wait).unwrap_or_else(|p| p.into_inner()).0;
                }
            }
        }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.shared.state.lock().unwrap_or_else(|p| p.into_inner()).shutdown = true;
        self.shared.cv.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One armed cycle. Pass [`CycleGuard::run_options`] to every run.
pub struct CycleGuard {
    shared: Arc<Shared>,
    generation: u64,
    run_options: Arc<RunOptions>,
    fired: Arc<AtomicBool>,
    deadline: Instant,
}

impl CycleGuard {
    /// The cycle's run options.
    pub fn run_options(&self) -> &RunOptions {
        &self.run_options
    }
    /// Whether the deadline has passed (runs in flight were, or are being,
    /// terminated; no new stage should start).
    pub fn fired(&self) -> bool {
        self.fired.load(Ordering::SeqCst) || Instant::now() >= self.deadline
    }
    /// The deadline.
    pub fn deadline(&self) -> Instant {
        self.deadline
    }
    /// Milliseconds left (0 when past).
    pub fn time_left_ms(&self) -> f64 {
        self.deadline.saturating_duration_since(Instant::now()).as_secs_f64() * 1e3
    }
}

impl Drop for CycleGuard {
    fn drop(&mut self) {
        disarm(&self.shared, self.generation);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Runtime;
    use std::time::Duration;

    fn slow_session() -> ort::session::Session {
        let rt = crate::runtime::try_default().expect("ONNX Runtime (cargo xtask setup, or ORT_DYLIB_PATH)");
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack/slow.onnx");
        Runtime::session(rt, &path).unwrap()
    }

    fn input() -> ndarray::Array2<f32> {
        ndarray::Array2::from_elem((256, 256), 0.01f32)
    }

    #[test]
    fn terminates_a_run_at_the_deadline() {
        let mut s = slow_session();
        let x = input();
        let wd = Watchdog::spawn().unwrap();
        // Unbounded: how long the run takes here.
        let t = Instant::now();
        {
            let g = wd.arm(Instant::now() + Duration::from_secs(60)).unwrap();
            s.run_with_options(ort::inputs![ort::value::TensorRef::from_array_view(&x).unwrap()], g.run_options())
                .unwrap();
            assert!(!g.fired());
        }
        let full = t.elapsed();
        assert!(full > Duration::from_millis(60), "slow.onnx ran in {full:?}, too fast to test termination");
        // Deadline at a fifth of that: the run stops early with an error and the guard says so.
        let budget = full / 5;
        let t = Instant::now();
        let g = wd.arm(Instant::now() + budget).unwrap();
        let ok = s
            .run_with_options(ort::inputs![ort::value::TensorRef::from_array_view(&x).unwrap()], g.run_options())
            .is_ok();
        let took = t.elapsed();
        assert!(!ok, "run finished despite the deadline");
        assert!(g.fired());
        assert!(took < full * 3 / 5, "terminated after {took:?}, the full run takes {full:?}");
        drop(g);
        // A fresh cycle runs normally again (fresh run options).
        let g = wd.arm(Instant::now() + Duration::from_secs(60)).unwrap();
        s.run_with_options(ort::inputs![ort::value::TensorRef::from_array_view(&x).unwrap()], g.run_options()).unwrap();
        assert!(!g.fired());
    }

    #[test]
    fn disarmed_guard_never_fires() {
        let _ = crate::runtime::try_default().expect("ONNX Runtime");
        let wd = Watchdog::spawn().unwrap();
        let g = wd.arm(Instant::now() + Duration::from_millis(20)).unwrap();
        let fired = g.fired.clone();
        drop(g);
        std::thread::sleep(Duration::from_millis(50));
        assert!(!fired.load(Ordering::SeqCst));
    }
}
