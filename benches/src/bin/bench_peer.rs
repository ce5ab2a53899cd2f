//! Peer process of the transport bench (`ecofusion-bench-peer <socket>`):
//! answers iceoryx2 and Unix-socket pings with their one-way latency.

fn main() -> std::process::ExitCode {
    let Some(socket) = std::env::args().nth(1) else {
        eprintln!("usage: ecofusion-bench-peer <socket path>");
        return std::process::ExitCode::from(2);
    };
    let t = ecofusion_client::Transport::from_env(None);
    match ecofusion_benches::transport::run_peer(&t, std::path::Path::new(&socket)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
