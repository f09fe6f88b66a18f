//! Process plumbing shared by the subcommands: logging, the tokio runtime, shutdown on
//! Ctrl-C / SIGTERM / a duration.

use std::time::Duration;

use teleop_bus::Shutdown;
use tracing_subscriber::EnvFilter;

/// Logs to stderr; `RUST_LOG` is honoured (default: info for our crates, warn for zenoh).
pub fn init_tracing() {
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn,zenoh_transport=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

/// The multi-thread runtime every subcommand runs on (2 workers: the size of the machines
/// we target, and enough for zenoh's own tasks).
pub fn build_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().thread_name("teleop").build()?)
}

/// A shutdown that fires on Ctrl-C, on SIGTERM (containers), or after `duration_s`.
pub fn shutdown_on_signal(duration_s: Option<f64>) -> Shutdown {
    let shutdown = Shutdown::new();
    let s = shutdown.clone();
    tokio::spawn(async move {
        let ctrl_c = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        #[cfg(unix)]
        let term = async {
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(mut sig) => {
                    sig.recv().await;
                }
                Err(_) => std::future::pending::<()>().await,
            }
        };
        #[cfg(not(unix))]
        let term = std::future::pending::<()>();
        let timer = async {
            match duration_s {
                Some(d) if d.is_finite() && d >= 0.0 => tokio::time::sleep(Duration::from_secs_f64(d)).await,
                _ => std::future::pending::<()>().await,
            }
        };
        tokio::select! {
            () = ctrl_c => tracing::info!("Ctrl-C: shutting down"),
            () = term => tracing::info!("SIGTERM: shutting down"),
            () = timer => tracing::info!("duration elapsed: shutting down"),
        }
        s.trigger();
    });
    shutdown
}
