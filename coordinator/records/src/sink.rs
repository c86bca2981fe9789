//! A run's writer on a thread of its own, so that a fleet's loop never waits on a file.
//!
//! The loop hands each record tick's rows and each link event to the writer thread through a
//! bounded queue, in buffers it gets back from that thread once they are written: once the
//! pool is made, nothing is allocated per tick. The loop waits only when the writer is a whole
//! pool of record ticks behind (a disk slower than the record rate), and then no row is lost.

use std::thread::JoinHandle;

use comm_range::LinkEvent;
use crossbeam::channel::{self, Receiver, Sender, TryRecvError};

use crate::writer::{OutputError, RunWriter};
use crate::RecordRow;

/// Record ticks that may wait for the writer before the loop waits for it (at the default
/// 10 Hz record rate, 6.4 s of records).
pub const RECORD_TICKS_IN_FLIGHT: usize = 64;

/// What the loop hands the writer thread.
enum Entry {
    Tick(Vec<RecordRow>),
    Link(LinkEvent),
    Flush,
}

/// A [`RunWriter`] written by a thread of its own; [`RecordSink::finish`] gives it back.
pub struct RecordSink {
    entries: Sender<Entry>,
    /// Row buffers the writer is done with.
    spare: Receiver<Vec<RecordRow>>,
    /// The writer's first error, after which it writes nothing more.
    failed: Receiver<OutputError>,
    writer: JoinHandle<RunWriter>,
}

/// The writer thread is gone, or could not start.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error("the records' writer thread stopped unexpectedly")]
    WriterGone,
    #[error("cannot start the records' writer thread: {0}")]
    Spawn(std::io::Error),
}

impl RecordSink {
    /// Start the writer thread on `writer`, with a pool of row buffers for `agents` agents.
    pub fn start(writer: RunWriter, agents: usize) -> Result<Self, SinkError> {
        // One entry per record tick in flight, and as many again for link events.
        let (entries, to_write) = channel::bounded(2 * RECORD_TICKS_IN_FLIGHT);
        let (give_back, spare) = channel::bounded(RECORD_TICKS_IN_FLIGHT);
        let (fail, failed) = channel::bounded(1);
        for _ in 0..RECORD_TICKS_IN_FLIGHT {
            // Cannot fail: the pool fills the channel's capacity exactly.
            let _ = give_back.try_send(Vec::with_capacity(agents));
        }
        let thread = std::thread::Builder::new()
            .name("records".into())
            .spawn(move || write_entries(writer, &to_write, &give_back, &fail))
            .map_err(SinkError::Spawn)?;
        Ok(Self {
            entries,
            spare,
            failed,
            writer: thread,
        })
    }

    /// Hand one record tick's rows (every agent's, in agent order) to the writer.
    pub fn record_tick(&mut self, rows: &[RecordRow]) -> Result<(), SinkError> {
        self.check()?;
        let mut buffer = self.spare.recv().map_err(|_| self.gone())?;
        buffer.clear();
        buffer.extend_from_slice(rows);
        self.send(Entry::Tick(buffer))
    }

    pub fn link_event(&mut self, event: LinkEvent) -> Result<(), SinkError> {
        self.check()?;
        self.send(Entry::Link(event))
    }

    /// Ask the writer to push what it buffered to disk (it does so when it gets there).
    pub fn flush(&mut self) -> Result<(), SinkError> {
        self.check()?;
        self.send(Entry::Flush)
    }

    /// Wait until everything handed over is written, and take the writer back (to finish the
    /// run's summary). The writer's error, if it had one, comes back instead.
    pub fn finish(self) -> Result<RunWriter, SinkError> {
        let RecordSink {
            entries,
            failed,
            writer,
            ..
        } = self;
        // Closing the queue ends the thread once it has written what is in it.
        drop(entries);
        let writer = writer.join().map_err(|_| SinkError::WriterGone)?;
        match failed.try_recv() {
            Ok(error) => Err(error.into()),
            Err(_) => Ok(writer),
        }
    }

    /// The writer's error, once it had one.
    fn check(&self) -> Result<(), SinkError> {
        match self.failed.try_recv() {
            Ok(error) => Err(error.into()),
            Err(TryRecvError::Empty) => Ok(()),
            Err(TryRecvError::Disconnected) => Err(SinkError::WriterGone),
        }
    }

    fn send(&self, entry: Entry) -> Result<(), SinkError> {
        self.entries.send(entry).map_err(|_| self.gone())
    }

    /// Why the writer thread no longer takes entries: its error, else it is gone.
    fn gone(&self) -> SinkError {
        match self.failed.try_recv() {
            Ok(error) => error.into(),
            Err(_) => SinkError::WriterGone,
        }
    }
}

/// The writer thread: write each entry, give its buffer back; after an error, say it once and
/// take the rest without writing (the loop stops at its next hand-over).
fn write_entries(
    mut writer: RunWriter,
    entries: &Receiver<Entry>,
    give_back: &Sender<Vec<RecordRow>>,
    fail: &Sender<OutputError>,
) -> RunWriter {
    let mut failed = false;
    for entry in entries {
        let written = match entry {
            Entry::Tick(rows) => {
                let written = if failed {
                    Ok(())
                } else {
                    writer.record_tick(&rows)
                };
                let _ = give_back.try_send(rows);
                written
            }
            Entry::Link(_) | Entry::Flush if failed => Ok(()),
            Entry::Link(event) => writer.link_event(event),
            Entry::Flush => writer.flush(),
        };
        if let Err(error) = written {
            failed = true;
            let _ = fail.try_send(error);
        }
    }
    if !failed {
        if let Err(error) = writer.flush() {
            let _ = fail.try_send(error);
        }
    }
    writer
}

#[cfg(test)]
mod tests {
    use super::*;
    use comm_range::LinkCause;

    fn scenario() -> scenario::Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenarios/paper-case2-cooperative.toml");
        scenario::Scenario::load(&path).expect("Case 2")
    }

    fn rows(scenario: &scenario::Scenario, tick: u64) -> Vec<RecordRow> {
        (0..scenario.agent_count())
            .map(|agent| RecordRow {
                tick,
                agent,
                state: control::vehicle::AgentState::at(scenario.initial_states[agent]),
                totals: Default::default(),
            })
            .collect()
    }

    /// Everything handed over is in the files once the sink finishes, in order, however far
    /// the loop ran ahead of the writer (more ticks than the pool holds).
    #[test]
    fn every_row_and_event_handed_over_is_written_in_order() {
        let scenario = scenario();
        let dir = tempfile::tempdir().expect("dir");
        let writer = RunWriter::create(dir.path(), &scenario).expect("writer");
        let mut sink = RecordSink::start(writer, scenario.agent_count()).expect("sink");
        let every = scenario.record_every_ticks();
        let ticks = 3 * RECORD_TICKS_IN_FLIGHT as u64;
        for record in 0..ticks {
            sink.record_tick(&rows(&scenario, record * every))
                .expect("handed over");
        }
        let event = LinkEvent {
            tick: every,
            agent_a: 0,
            agent_b: 1,
            lost: true,
            cause: LinkCause::Range,
        };
        sink.link_event(event).expect("event");
        let writer = sink.finish().expect("written");
        let summary = writer.finish(None).expect("summary");
        assert_eq!(summary.record_ticks, ticks);
        let trajectory =
            std::fs::read_to_string(dir.path().join("trajectory.csv")).expect("trajectory");
        let times: Vec<f64> = trajectory
            .lines()
            .skip(1)
            .map(|line| {
                line.split(',')
                    .next()
                    .and_then(|t| t.parse().ok())
                    .expect("t")
            })
            .collect();
        assert_eq!(times.len() as u64, ticks * scenario.agent_count() as u64);
        assert!(times.windows(2).all(|pair| pair[0] <= pair[1]));
        assert_eq!(
            times.last().copied(),
            Some(scenario.tick_time_s((ticks - 1) * every))
        );
        let links = std::fs::read_to_string(dir.path().join("links.csv")).expect("links");
        assert_eq!(links.lines().count(), 2, "{links}");
    }
}
