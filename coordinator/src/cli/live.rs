//! `--live`: the Foxglove live view of `run`, `soak`, `simulate` and `replay`.

use std::net::SocketAddr;

use anyhow::Result;

/// The `--live` flag, the same on every command that has it.
#[derive(clap::Args, Clone, Debug)]
pub struct LiveArgs {
    /// Serve the run live to Foxglove as it goes: a WebSocket server (foxglove.websocket.v1)
    /// on ADDR:PORT, 127.0.0.1:8765 when none is given, carrying run.mcap's channels (in
    /// Foxglove: Open connection, Foxglove WebSocket, ws://ADDR:PORT; docs/live-view.md has a
    /// layout). The stream is not authenticated: give an address other than 127.0.0.1 only on
    /// a network you trust. A port already taken stops the command before anything starts.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, default_missing_value = live::DEFAULT_ADDRESS)]
    pub live: Option<SocketAddr>,
}

impl LiveArgs {
    /// Listen where `--live` says (nothing without it), and say where on stderr.
    pub fn bind(&self, quiet: bool) -> Result<Option<live::LiveServer>> {
        let Some(address) = self.live else {
            return Ok(None);
        };
        let server = live::LiveServer::bind(address)?;
        if !quiet {
            eprintln!(
                "live view: ws://{} (Foxglove: Open connection, Foxglove WebSocket)",
                server.address()
            );
        }
        Ok(Some(server))
    }
}
