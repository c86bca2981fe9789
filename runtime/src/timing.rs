//! What an agent measures about its own loop, into histograms sized up front so that
//! recording never allocates.

use std::io::{Read, Write};
use std::path::Path;
use std::time::Duration;

use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;

/// Highest value a histogram holds: 60 s in nanoseconds (larger values saturate).
const HIGHEST_NS: u64 = 60_000_000_000;
/// Significant digits: 1 % resolution (a p99 of 1.2 ms is known to 12 us). At 3 digits (0.1 %)
/// a histogram's counts took 476 KiB, and an agent's two sets of five, resident under
/// `mlockall`, 4.8 of its 21 MiB; at 2 digits each takes about 30 KiB.
const SIGNIFICANT_DIGITS: u8 = 2;

/// The stack of a thread beside the loop (the interval log's writer, the coordinator watch).
/// Rust's default is 2 MiB, and `mlockall` makes every byte of it resident: an agent's largest
/// mapping after its binary. What these threads run (deflating a histogram, listing nodes)
/// needs far less.
pub const HELPER_STACK_BYTES: usize = 256 * 1024;

/// What the loop measures, each into a histogram of its own (nanoseconds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Figure {
    /// How late the loop woke after a tick's deadline.
    WakeLateness,
    /// From a neighbour's send to this agent's receipt of the state.
    OneHopLatency,
    /// Age of a neighbour's state when the law used it.
    DataAge,
    /// From the wake-up to the published state: the tick's own work.
    Compute,
    /// [`Figure::OneHopLatency`] of the neighbours that fly on another host only (a fleet
    /// across hosts; empty on one host).
    CrossHostOneHopLatency,
}

impl Figure {
    /// Every figure, in the order the histograms are stored and written.
    pub const ALL: [Figure; 5] = [
        Figure::WakeLateness,
        Figure::OneHopLatency,
        Figure::DataAge,
        Figure::Compute,
        Figure::CrossHostOneHopLatency,
    ];

    /// The figure's key in files: the interval log's tag, the timing report's field.
    pub const fn key(self) -> &'static str {
        match self {
            Figure::WakeLateness => "wake_lateness_ns",
            Figure::OneHopLatency => "one_hop_latency_ns",
            Figure::DataAge => "data_age_ns",
            Figure::Compute => "compute_ns",
            Figure::CrossHostOneHopLatency => "cross_host_one_hop_latency_ns",
        }
    }

    /// The figure a file's key names.
    pub fn from_key(key: &str) -> Option<Figure> {
        Figure::ALL.into_iter().find(|f| f.key() == key)
    }
}

/// Counters kept beside the histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopCounters {
    pub ticks: u64,
    /// Ticks whose work ended after the next tick's deadline.
    pub deadline_overruns: u64,
    /// Neighbour samples that were replaced before this agent read them (sequence gaps).
    pub overwritten_samples: u64,
    /// Neighbour states not used because they were too old (treated as a lost link).
    pub stale_neighbour_uses: u64,
    /// Messages refused: non-finite values, unknown agent, sequence going backwards.
    pub rejected_messages: u64,
    /// Ticks a late loop integrated without their own wake-up and exchange (caught up).
    pub caught_up_ticks: u64,
}

const COUNTERS: usize = 6;
/// The counters' names, in [`LoopCounters::to_array`]'s order (also the interval log's keys).
const COUNTER_NAMES: [&str; COUNTERS] = [
    "ticks",
    "deadline_overruns",
    "overwritten_samples",
    "stale_neighbour_uses",
    "rejected_messages",
    "caught_up_ticks",
];

impl LoopCounters {
    fn to_array(self) -> [u64; COUNTERS] {
        [
            self.ticks,
            self.deadline_overruns,
            self.overwritten_samples,
            self.stale_neighbour_uses,
            self.rejected_messages,
            self.caught_up_ticks,
        ]
    }

    fn from_array(a: [u64; COUNTERS]) -> Self {
        Self {
            ticks: a[0],
            deadline_overruns: a[1],
            overwritten_samples: a[2],
            stale_neighbour_uses: a[3],
            rejected_messages: a[4],
            caught_up_ticks: a[5],
        }
    }
}

/// One agent's timing figures.
#[derive(Debug, Clone)]
pub struct LoopTimings {
    /// In [`Figure::ALL`]'s order; reached through [`LoopTimings::histogram`].
    histograms: [Histogram<u64>; 5],
    pub counters: LoopCounters,
}

/// Why a timing file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TimingFileError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a timing file: {message}")]
    Format { path: String, message: String },
}

impl LoopTimings {
    pub fn new() -> Self {
        let make = || {
            Histogram::new_with_bounds(1, HIGHEST_NS, SIGNIFICANT_DIGITS)
                .expect("constant bounds are valid")
        };
        Self {
            histograms: [make(), make(), make(), make(), make()],
            counters: LoopCounters::default(),
        }
    }

    #[inline]
    pub fn record(&mut self, figure: Figure, value_ns: u64) {
        // Never allocates: the histogram does not auto-resize; values past the top saturate.
        self.histograms[figure as usize].saturating_record(value_ns.max(1));
    }

    pub fn histogram(&self, figure: Figure) -> &Histogram<u64> {
        &self.histograms[figure as usize]
    }

    /// Every figure with its histogram, in [`Figure::ALL`]'s order.
    pub fn figures(&self) -> impl Iterator<Item = (Figure, &Histogram<u64>)> {
        Figure::ALL.into_iter().zip(&self.histograms)
    }

    /// Empty every histogram and counter (keeps the allocation).
    pub fn reset(&mut self) {
        for histogram in &mut self.histograms {
            histogram.reset();
        }
        self.counters = LoopCounters::default();
    }

    /// Add another agent's figures (for the fleet-wide report).
    pub fn merge(&mut self, other: &LoopTimings) {
        for (mine, theirs) in self.histograms.iter_mut().zip(&other.histograms) {
            // Same bounds on both sides, so this cannot fail.
            let _ = mine.add(theirs);
        }
        let a = self.counters.to_array();
        let b = other.counters.to_array();
        self.counters = LoopCounters::from_array(std::array::from_fn(|i| a[i] + b[i]));
    }

    /// Write the figures to `path` (histograms in HdrHistogram's V2 encoding).
    pub fn write_to(&self, path: &Path) -> Result<(), TimingFileError> {
        let io = |source| TimingFileError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut bytes = Vec::new();
        bytes.extend_from_slice(b"QFTIMING2");
        for value in self.counters.to_array() {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
        for histogram in &self.histograms {
            let mut encoded = Vec::new();
            V2Serializer::new()
                .serialize(histogram, &mut encoded)
                .map_err(|e| TimingFileError::Format {
                    path: path.display().to_string(),
                    message: format!("{e:?}"),
                })?;
            bytes.extend_from_slice(&(encoded.len() as u64).to_le_bytes());
            bytes.extend_from_slice(&encoded);
        }
        let mut file = std::fs::File::create(path).map_err(io)?;
        file.write_all(&bytes).map_err(io)
    }

    pub fn read_from(path: &Path) -> Result<LoopTimings, TimingFileError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| TimingFileError::Io {
            path: name.clone(),
            source,
        })?;
        let format = |message: &str| TimingFileError::Format {
            path: name.clone(),
            message: message.to_string(),
        };
        let rest = bytes
            .strip_prefix(b"QFTIMING2")
            .ok_or_else(|| format("bad magic"))?;
        let mut reader = rest;
        let next_u64 = |reader: &mut &[u8]| -> Result<u64, TimingFileError> {
            let mut word = [0u8; 8];
            reader
                .read_exact(&mut word)
                .map_err(|_| format("truncated"))?;
            Ok(u64::from_le_bytes(word))
        };
        let mut counters = [0u64; COUNTERS];
        for c in &mut counters {
            *c = next_u64(&mut reader)?;
        }
        let mut timings = LoopTimings::new();
        timings.counters = LoopCounters::from_array(counters);
        for histogram in &mut timings.histograms {
            let len = next_u64(&mut reader)? as usize;
            if reader.len() < len {
                return Err(format("truncated histogram"));
            }
            let (encoded, tail) = reader.split_at(len);
            *histogram = Deserializer::new()
                .deserialize(&mut &encoded[..])
                .map_err(|e| format(&format!("{e:?}")))?;
            reader = tail;
        }
        Ok(timings)
    }
}

/// What the loop records into: the current interval's value chunks when interval reports are
/// on (the reporter thread adds them to the interval's histograms and each interval into the
/// whole run's, off the loop; see [`ValueChunk`]), the whole run's histograms otherwise.
/// [`AgentTimings::settle`] brings the reporter's sum back into `total` at the end.
pub struct AgentTimings {
    pub total: LoopTimings,
    pub interval: Option<IntervalHandoff>,
    /// The reporter thread, which returns the sum of every interval it was handed.
    pub reporter: Option<std::thread::JoinHandle<LoopTimings>>,
}

impl AgentTimings {
    pub fn new() -> Self {
        Self {
            total: LoopTimings::new(),
            interval: None,
            reporter: None,
        }
    }

    #[inline]
    pub fn record(&mut self, figure: Figure, value_ns: u64) {
        match &mut self.interval {
            Some(interval) => interval.record(figure, value_ns),
            None => self.total.record(figure, value_ns),
        }
    }

    #[inline]
    pub fn count(&mut self, add: impl Fn(&mut LoopCounters)) {
        match &mut self.interval {
            Some(interval) => add(interval.counters()),
            None => add(&mut self.total.counters),
        }
    }

    /// Off the loop, at the end however the run ended: hand the last, partial interval to the
    /// reporter, wait for it and add its sum of every interval into `total`. Idempotent.
    pub fn settle(&mut self, now_ns: u64) {
        if let Some(interval) = self.interval.take() {
            interval.finish(now_ns);
        }
        // The reporter ends once the handoff is gone.
        if let Some(handle) = self.reporter.take() {
            if let Ok(sum) = handle.join() {
                self.total.merge(&sum);
            }
        }
    }
}

impl Default for AgentTimings {
    fn default() -> Self {
        Self::new()
    }
}

/// One interval's counters (and the values the loop had to add itself, see
/// [`IntervalHandoff::record`]), on its way from the loop to the reporter thread.
pub struct IntervalRecord {
    pub timings: LoopTimings,
    pub start_ns: u64,
    pub end_ns: u64,
}

/// Values recorded per chunk: 32 KiB, about half a second of a 1 kHz agent on a ring.
const CHUNK_VALUES: usize = 4096;
/// Chunks per agent: one filling on the loop, the others with the reporter or coming back.
const CHUNKS: usize = 4;
/// A recorded value keeps its figure in the top bits (five figures fit in three bits;
/// values saturate at [`HIGHEST_NS`] anyway, far below `1 << FIGURE_SHIFT`).
const FIGURE_SHIFT: u32 = 61;
const VALUE_MASK: u64 = (1 << FIGURE_SHIFT) - 1;

/// Values the loop recorded that are not in a histogram yet. The loop only appends to a
/// buffer it wrote a moment ago; the reporter adds a whole chunk to its histograms at once,
/// their counts then in its cache. Recorded straight into the histograms (200 KiB each, cold
/// again after the other agents of the core ran), the values took a tenth of the fleet's CPU
/// at 64 agents on two cores (70.5-70.8 % against 77.8-81.0 % without them).
pub struct ValueChunk {
    packed: Vec<u64>,
}

impl ValueChunk {
    fn new() -> Box<Self> {
        let mut packed = Vec::with_capacity(CHUNK_VALUES);
        // Written once here, so that its pages are in before the loop fills it: memory is
        // locked as it is first touched (`rt::apply_realtime`), and a chunk's first fill would
        // otherwise take a page fault every 512 values on the loop. (`vec![0; n]` would not
        // do: zeroed memory comes from the kernel untouched.)
        packed
            .spare_capacity_mut()
            .fill(std::mem::MaybeUninit::new(0));
        std::hint::black_box(&mut packed);
        Box::new(Self { packed })
    }

    fn is_full(&self) -> bool {
        self.packed.len() == self.packed.capacity()
    }

    /// Never allocates: the caller hands a full chunk over before it pushes.
    fn push(&mut self, figure: Figure, value_ns: u64) {
        debug_assert!(!self.is_full());
        self.packed
            .push(((figure as u64) << FIGURE_SHIFT) | value_ns.min(VALUE_MASK));
    }

    /// Add every value to `timings`' histograms and empty the chunk (keeps its allocation).
    fn drain_into(&mut self, timings: &mut LoopTimings) {
        for packed in self.packed.drain(..) {
            let figure = Figure::ALL[(packed >> FIGURE_SHIFT) as usize];
            timings.record(figure, packed & VALUE_MASK);
        }
    }
}

/// What the loop hands the reporter, in the order it happened: an interval's values come
/// before the interval's end.
enum ToReporter {
    Values(Box<ValueChunk>),
    Interval(Box<IntervalRecord>),
}

/// Hands each interval's values and counters from the loop to a reporter thread and gets
/// emptied buffers back, so that the loop neither allocates, locks nor does I/O: two boxed
/// interval records and [`CHUNKS`] value chunks circulate through bounded channels, each large
/// enough for everything that circulates, so a send never fails while the reporter lives.
pub struct IntervalHandoff {
    current: Box<IntervalRecord>,
    values: Box<ValueChunk>,
    to_reporter: crossbeam::channel::Sender<ToReporter>,
    spares: crossbeam::channel::Receiver<Box<IntervalRecord>>,
    spare_values: crossbeam::channel::Receiver<Box<ValueChunk>>,
    /// Intervals merged into the next one because the reporter was still busy.
    pub late_handoffs: u64,
}

impl IntervalHandoff {
    /// The counters of the interval under way.
    pub fn counters(&mut self) -> &mut LoopCounters {
        &mut self.current.timings.counters
    }

    /// Record one value of the interval under way.
    #[inline]
    pub fn record(&mut self, figure: Figure, value_ns: u64) {
        if self.values.is_full() {
            self.hand_over_values();
        }
        self.values.push(figure, value_ns);
    }

    /// The chunk goes to the reporter and an empty one takes its place. With none back yet
    /// (the reporter is seconds behind), the loop adds the chunk to the interval itself, as it
    /// recorded every value before chunks: slower, but no value is lost or misplaced.
    fn hand_over_values(&mut self) {
        let Ok(empty) = self.spare_values.try_recv() else {
            self.values.drain_into(&mut self.current.timings);
            return;
        };
        let full = std::mem::replace(&mut self.values, empty);
        if let Err(unsent) = self.to_reporter.try_send(ToReporter::Values(full)) {
            // Only without a reporter: its values stay with the interval.
            if let ToReporter::Values(mut full) = unsent.into_inner() {
                full.drain_into(&mut self.current.timings);
            }
        }
    }

    /// Close the interval at `now_ns` and start the next one. If the reporter has not handed
    /// back the previous record yet, the interval simply goes on (and is reported with the
    /// next).
    pub fn rotate(&mut self, now_ns: u64) {
        let Ok(spare) = self.spares.try_recv() else {
            self.late_handoffs += 1;
            return;
        };
        self.hand_over_interval(spare, now_ns);
    }

    /// The interval's values, then the interval itself, go to the reporter; `spare` becomes
    /// the interval under way.
    fn hand_over_interval(&mut self, mut spare: Box<IntervalRecord>, now_ns: u64) {
        if !self.values.packed.is_empty() {
            self.hand_over_values();
        }
        spare.start_ns = now_ns;
        let mut full = std::mem::replace(&mut self.current, spare);
        full.end_ns = now_ns;
        // Cannot fail while the reporter lives (room for every record); without it, the
        // interval has nowhere to go.
        let _ = self.to_reporter.try_send(ToReporter::Interval(full));
    }

    /// Hand over the last, partial interval (off the loop: may wait for the reporter).
    pub fn finish(mut self, now_ns: u64) {
        if let Ok(spare) = self.spares.recv_timeout(Duration::from_secs(2)) {
            self.hand_over_interval(spare, now_ns);
        }
    }
}

/// The reporter's ends of the handoff's channels.
struct ReporterEnds {
    from_loop: crossbeam::channel::Receiver<ToReporter>,
    to_loop: crossbeam::channel::Sender<Box<IntervalRecord>>,
    values_to_loop: crossbeam::channel::Sender<Box<ValueChunk>>,
    /// The reporter's histograms of the interval under way.
    interval: LoopTimings,
}

/// A handoff and the reporter's ends of its channels, every buffer allocated.
fn handoff_channels() -> (IntervalHandoff, ReporterEnds) {
    let (to_reporter, from_loop) = crossbeam::channel::bounded(CHUNKS + 2);
    let (to_loop, spares) = crossbeam::channel::bounded(1);
    let (values_to_loop, spare_values) = crossbeam::channel::bounded(CHUNKS);
    let blank = || {
        Box::new(IntervalRecord {
            timings: LoopTimings::new(),
            start_ns: 0,
            end_ns: 0,
        })
    };
    let _ = to_loop.send(blank());
    for _ in 1..CHUNKS {
        let _ = values_to_loop.send(ValueChunk::new());
    }
    let handoff = IntervalHandoff {
        current: blank(),
        values: ValueChunk::new(),
        to_reporter,
        spares,
        spare_values,
        late_handoffs: 0,
    };
    let ends = ReporterEnds {
        from_loop,
        to_loop,
        values_to_loop,
        interval: LoopTimings::new(),
    };
    (handoff, ends)
}

impl ReporterEnds {
    /// Wait for the next interval: its values go into [`ReporterEnds::interval`] as they come,
    /// and the interval's record comes back with them (fallback values and counters included).
    /// `None` once the loop's handoff is gone.
    fn next_interval(&mut self) -> Option<Box<IntervalRecord>> {
        loop {
            match self.from_loop.recv().ok()? {
                ToReporter::Values(mut chunk) => {
                    chunk.drain_into(&mut self.interval);
                    // The loop may be gone already; the chunk then has no use.
                    let _ = self.values_to_loop.send(chunk);
                }
                ToReporter::Interval(mut record) => {
                    self.interval.merge(&record.timings);
                    record.timings.reset();
                    return Some(record);
                }
            }
        }
    }
}

/// The interval reporter, made ready before the run: its thread started and its histogram
/// sets allocated (about 10 ms of page faults and zeroing under `mlockall`, which 128 agents
/// doing it at Start turned into a 0.6 s late fleet), its file not created yet.
pub struct PreparedReporter {
    path: std::path::PathBuf,
    handoff: IntervalHandoff,
    begin: crossbeam::channel::Sender<u64>,
    created: crossbeam::channel::Receiver<std::io::Result<()>>,
    handle: std::thread::JoinHandle<LoopTimings>,
}

/// Start the reporter thread that will append every interval to `path` as an HdrHistogram
/// interval log (`.hlog`, one tagged histogram per figure), flushed as it goes, so that a run
/// killed half-way still leaves its figures. Nothing is written until
/// [`PreparedReporter::begin`]; the thread ends when the handoff (or the prepared reporter)
/// is dropped.
pub fn prepare_interval_reporter(path: &Path) -> Result<PreparedReporter, TimingFileError> {
    let (begin, begun) = crossbeam::channel::bounded::<u64>(1);
    let (report_created, created) = crossbeam::channel::bounded::<std::io::Result<()>>(1);
    let (handoff, mut ends) = handoff_channels();
    let file_path = path.to_path_buf();
    let handle = std::thread::Builder::new()
        .name("interval-log".to_string())
        .stack_size(HELPER_STACK_BYTES)
        .spawn(move || {
            // Deflating four histograms takes milliseconds: at the loop's SCHED_FIFO priority,
            // 64 agents doing it at each interval's end would stall the fleet for tens of them.
            let _ = crate::rt::leave_realtime();
            let Ok(start_ns) = begun.recv() else {
                return LoopTimings::new();
            };
            // Unbuffered: each interval reaches the file as soon as it is written.
            let mut writer = match std::fs::File::create(&file_path) {
                Ok(file) => {
                    let _ = report_created.send(Ok(()));
                    file
                }
                Err(e) => {
                    let _ = report_created.send(Err(e));
                    return LoopTimings::new();
                }
            };
            write_interval_log(&mut writer, start_ns, &mut ends)
        })
        .map_err(|source| TimingFileError::Io {
            path: path.display().to_string(),
            source,
        })?;
    Ok(PreparedReporter {
        path: path.to_path_buf(),
        handoff,
        begin,
        created,
        handle,
    })
}

impl PreparedReporter {
    /// Create the log, its times counted from `start_ns` (the fleet's tick 0), and start the
    /// first interval now. The thread returns the sum of every interval (see
    /// [`AgentTimings::settle`]).
    pub fn begin(
        mut self,
        start_ns: u64,
    ) -> Result<(IntervalHandoff, std::thread::JoinHandle<LoopTimings>), TimingFileError> {
        let error = |source| TimingFileError::Io {
            path: self.path.display().to_string(),
            source,
        };
        let gone = || std::io::Error::other("the interval reporter thread is gone");
        self.begin.send(start_ns).map_err(|_| error(gone()))?;
        self.created
            .recv()
            .map_err(|_| error(gone()))?
            .map_err(error)?;
        self.handoff.current.start_ns = start_ns;
        Ok((self.handoff, self.handle))
    }
}

/// The reporter's loop: every interval from the loop appended to `writer` and added into the
/// whole run's figures, each set handed back emptied; returns the whole run's figures.
fn write_interval_log(
    writer: &mut std::fs::File,
    start_ns: u64,
    ends: &mut ReporterEnds,
) -> LoopTimings {
    let mut total = LoopTimings::new();
    let mut serializer = hdrhistogram::serialization::V2DeflateSerializer::new();
    // A log that cannot start still sums: the whole run's figures do not depend on the file.
    let mut log = hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder::new()
        .add_comment("quadfleet agent loop timings, one tagged histogram per figure (ns)")
        .begin_log_with(writer, &mut serializer)
        .ok();
    while let Some(record) = ends.next_interval() {
        let interval = &mut ends.interval;
        total.merge(interval);
        if let Some(log) = log.as_mut() {
            let start = Duration::from_nanos(record.start_ns.saturating_sub(start_ns));
            let length = Duration::from_nanos(record.end_ns.saturating_sub(record.start_ns));
            for (figure, histogram) in interval.figures() {
                let tag = hdrhistogram::serialization::interval_log::Tag::new(figure.key());
                let _ = log.write_histogram(histogram, start, length, tag);
            }
            let mut comment = format!("counters start_s={:.3}", start.as_secs_f64());
            for (name, value) in COUNTER_NAMES.iter().zip(interval.counters.to_array()) {
                comment.push_str(&format!(" {name}={value}"));
            }
            let _ = log.write_comment(&comment);
        }
        interval.reset();
        if ends.to_loop.send(record).is_err() {
            break;
        }
    }
    total
}

impl Default for LoopTimings {
    fn default() -> Self {
        Self::new()
    }
}

/// Follows an interval log as its writer appends to it: each read returns what the whole
/// lines added since the last read hold.
#[derive(Debug, Clone)]
pub struct IntervalLogFollower {
    path: std::path::PathBuf,
    offset: u64,
}

impl IntervalLogFollower {
    pub fn new(path: std::path::PathBuf) -> Self {
        Self { path, offset: 0 }
    }

    /// The intervals written since the last read (none while the file is missing).
    pub fn read_new(&mut self) -> IntervalLogPart {
        use std::io::{Seek, SeekFrom};
        let mut bytes = Vec::new();
        let read = std::fs::File::open(&self.path).and_then(|mut file| {
            file.seek(SeekFrom::Start(self.offset))?;
            file.read_to_end(&mut bytes)
        });
        if read.is_err() {
            return IntervalLogPart::default();
        }
        // A line being written stays for the next read.
        let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        self.offset += complete as u64;
        parse_interval_log(&bytes[..complete])
    }
}

/// What some complete lines of an interval log (`.hlog`) hold, merged.
#[derive(Debug, Clone, Default)]
pub struct IntervalLogPart {
    /// Intervals found (counted by their lateness histogram).
    pub intervals: usize,
    pub timings: LoopTimings,
}

/// Read lines written by [`prepare_interval_reporter`]: its tagged histograms and its
/// `#counters` comments. Works on any run of whole lines, so a reader can follow the log as
/// it grows; a line it cannot read is skipped.
pub fn parse_interval_log(bytes: &[u8]) -> IntervalLogPart {
    use base64::Engine as _;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    let mut part = IntervalLogPart::default();
    for entry in IntervalLogIterator::new(bytes).flatten() {
        let LogEntry::Interval(interval) = entry else {
            continue;
        };
        let Some(figure) = interval
            .tag()
            .and_then(|tag| Figure::from_key(tag.as_str()))
        else {
            continue;
        };
        let Ok(encoded) =
            base64::engine::general_purpose::STANDARD.decode(interval.encoded_histogram())
        else {
            continue;
        };
        let Ok(histogram) = Deserializer::new().deserialize::<u64, _>(&mut &encoded[..]) else {
            continue;
        };
        if figure == Figure::WakeLateness {
            part.intervals += 1;
        }
        // Same bounds as every agent's (or refused whole): a histogram that does not fit is
        // not from this log's writer.
        let _ = part.timings.histograms[figure as usize].add(&histogram);
    }
    let text = String::from_utf8_lossy(bytes);
    let mut counters = part.timings.counters.to_array();
    for line in text.lines().filter_map(|l| l.strip_prefix("#counters ")) {
        for (key, value) in line.split_whitespace().filter_map(|f| f.split_once('=')) {
            let Ok(value) = value.parse::<u64>() else {
                continue;
            };
            if let Some(i) = COUNTER_NAMES.iter().position(|name| *name == key) {
                counters[i] += value;
            }
        }
    }
    part.timings.counters = LoopCounters::from_array(counters);
    part
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With interval reports on, the loop records each value once (into the interval) and the
    /// whole run's figures still hold every value once the reporter's sum is settled back.
    #[test]
    fn the_whole_run_is_the_sum_of_its_intervals_recorded_once() {
        let dir = std::env::temp_dir().join(format!("qf-intervals-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("agent-1.hlog");
        let (handoff, handle) = prepare_interval_reporter(&path)
            .expect("reporter")
            .begin(0)
            .expect("log created");
        let mut timings = AgentTimings::new();
        timings.interval = Some(handoff);
        timings.reporter = Some(handle);
        let mut recorded = 0;
        for interval in 0..5u64 {
            for value in 1..=100u64 {
                timings.record(Figure::WakeLateness, value * 1000);
                timings.count(|c| c.ticks += 1);
                recorded += 1;
            }
            // The loop's histogram holds this interval only.
            assert_eq!(timings.total.histogram(Figure::WakeLateness).len(), 0);
            if let Some(handoff) = &mut timings.interval {
                handoff.rotate((interval + 1) * 1_000_000_000);
            }
            // Give the reporter its turn, as ten seconds of flight would.
            std::thread::sleep(Duration::from_millis(20));
        }
        timings.settle(6_000_000_000);
        assert_eq!(
            timings.total.histogram(Figure::WakeLateness).len(),
            recorded
        );
        assert_eq!(timings.total.counters.ticks, recorded);
        timings.settle(7_000_000_000);
        assert_eq!(
            timings.total.counters.ticks, recorded,
            "settling twice adds nothing"
        );
        let part = parse_interval_log(&std::fs::read(&path).expect("log"));
        assert_eq!(
            part.timings.counters.ticks, recorded,
            "the log holds every interval"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Each interval's values reach the reporter's histograms of that interval, however many
    /// chunks they fill, and the chunks come back for the next interval.
    #[test]
    fn an_interval_holds_its_own_values_across_chunks() {
        let (mut handoff, mut ends) = handoff_channels();
        let many = 3 * CHUNK_VALUES as u64 + 5;
        for value in 1..=many {
            handoff.record(Figure::WakeLateness, value);
            handoff.counters().ticks += 1;
        }
        handoff.record(Figure::Compute, 7_000);
        handoff.rotate(1_000);

        let first = ends.next_interval().expect("first interval");
        assert_eq!((first.start_ns, first.end_ns), (0, 1_000));
        let lateness = ends.interval.histogram(Figure::WakeLateness);
        assert_eq!(lateness.len(), many);
        assert!(lateness.equivalent(lateness.max(), many));
        assert_eq!(ends.interval.histogram(Figure::Compute).len(), 1);
        assert_eq!(ends.interval.histogram(Figure::DataAge).len(), 0);
        assert_eq!(ends.interval.counters.ticks, many);
        ends.interval.reset();
        let _ = ends.to_loop.send(first);

        for _ in 0..10 {
            handoff.record(Figure::DataAge, 9_000);
        }
        handoff.rotate(2_000);
        let second = ends.next_interval().expect("second interval");
        assert_eq!((second.start_ns, second.end_ns), (1_000, 2_000));
        assert_eq!(ends.interval.histogram(Figure::DataAge).len(), 10);
        assert_eq!(ends.interval.histogram(Figure::WakeLateness).len(), 0);
        assert_eq!(
            handoff.spare_values.len(),
            CHUNKS - 1,
            "every chunk handed over came back"
        );
    }

    /// A reporter that hands no chunk back leaves the loop recording into the interval's
    /// record itself: every value still arrives, in its own interval.
    #[test]
    fn a_reporter_behind_loses_no_value() {
        let (mut handoff, mut ends) = handoff_channels();
        let many = 5 * CHUNK_VALUES as u64;
        for value in 1..=many {
            handoff.record(Figure::OneHopLatency, value);
        }
        assert_eq!(
            handoff
                .current
                .timings
                .histogram(Figure::OneHopLatency)
                .len(),
            CHUNK_VALUES as u64,
            "the fourth chunk had no spare to swap with"
        );
        handoff.rotate(1_000);
        let _ = ends.next_interval().expect("the interval");
        let latency = ends.interval.histogram(Figure::OneHopLatency);
        assert_eq!(latency.len(), many);
        assert!(latency.equivalent(latency.max(), many));
    }

    #[test]
    fn timing_file_round_trips() {
        let mut timings = LoopTimings::new();
        for v in [1_000u64, 20_000, 3_000_000] {
            timings.record(Figure::WakeLateness, v);
        }
        timings.counters.deadline_overruns = 7;
        let dir = std::env::temp_dir().join(format!("qf-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("t.bin");
        timings.write_to(&path).expect("write");
        let back = LoopTimings::read_from(&path).expect("read");
        assert_eq!(back.counters.deadline_overruns, 7);
        let lateness = |t: &LoopTimings| t.histogram(Figure::WakeLateness).clone();
        assert_eq!(lateness(&back).len(), 3);
        assert_eq!(lateness(&back).max(), lateness(&timings).max());
        std::fs::remove_dir_all(&dir).ok();
    }
}
