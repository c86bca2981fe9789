//! PNG plots of a run, drawn from its `trajectory.csv` and `links.csv`: each channel against
//! time with the reference (the paper's Figures 5-8), and altitude snapshots with the lost
//! links marked (Figures 9-10).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use control::plant::idx;
use control::vehicle::{channel_index, CHANNELS};
use plotters::prelude::*;
use scenario::Scenario;

use records::summary::{FaultKind, Summary};
use records::{RunFile, RunPlot, SUMMARY_FILE};

/// Why the plots of a run could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error(transparent)]
    Records(#[from] records::replay::ReplayError),
    #[error("no TrueType font found (looked for {0}); install fonts-dejavu-core")]
    NoFont(String),
    #[error("drawing {}: {source}", path.display())]
    Draw { path: PathBuf, source: DrawError },
    #[error("removing the earlier plot {}: {source}", path.display())]
    Remove {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What the drawing backend refused. plotters' error type is generic over its backend; this is
/// its message, so that one type serves every chart.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DrawError(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(error: DrawingAreaErrorKind<E>) -> Self {
        DrawError(error.to_string())
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// Every chart is this size, its legend in a column of [`LEGEND_WIDTH`] right of the data, so
/// that no legend covers a curve.
const CHART_SIZE: (u32, u32) = (1200, 600);
const LEGEND_WIDTH: u32 = 220;
/// Legend lines that fit beside a chart; the rest are summed up in one line.
const LEGEND_LINES: usize = 22;

/// One line of a legend: a label and its colour, drawn as a line, a dot or a dashed line.
struct LegendEntry {
    label: String,
    color: RGBAColor,
    mark: Mark,
}

#[derive(Clone, Copy)]
enum Mark {
    Line,
    Dot,
    Dashed,
}

impl LegendEntry {
    fn new(label: impl Into<String>, color: RGBAColor, mark: Mark) -> Self {
        Self {
            label: label.into(),
            color,
            mark,
        }
    }
}

fn split_legend<'a>(root: &Area<'a>) -> (Area<'a>, Area<'a>) {
    let (width, _) = root.dim_in_pixel();
    root.split_horizontally(width.saturating_sub(LEGEND_WIDTH))
}

/// The width a legend's label may take, in pixels (right of its mark).
const LEGEND_TEXT_WIDTH: u32 = LEGEND_WIDTH - 48;

fn draw_legend(area: &Area<'_>, entries: &[LegendEntry]) -> Result<(), DrawError> {
    let font: TextStyle = ("sans-serif", 16).into();
    let width_of = |text: &str| area.estimate_text_size(text, &font).map_or(0, |(w, _)| w);
    let mut row = 0usize;
    for (i, entry) in entries.iter().enumerate() {
        let lines = wrap_label(&entry.label, LEGEND_TEXT_WIDTH, width_of);
        // The last row says what did not fit.
        if row + lines.len() >= LEGEND_LINES && i + 1 < entries.len() {
            let y = 50 + 24 * row as i32;
            area.draw(&Text::new(
                format!("... and {} more", entries.len() - i),
                (42, y - 9),
                font.clone(),
            ))?;
            break;
        }
        let y = 50 + 24 * row as i32;
        match entry.mark {
            Mark::Line => area.draw(&PathElement::new(
                vec![(8, y), (34, y)],
                entry.color.stroke_width(2),
            ))?,
            Mark::Dot => area.draw(&Circle::new((21, y), 4, entry.color.filled()))?,
            Mark::Dashed => {
                for x in [8, 20, 32] {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + 7, y)],
                        entry.color.stroke_width(2),
                    ))?;
                }
            }
        }
        for line in lines {
            let y = 50 + 24 * row as i32;
            area.draw(&Text::new(line, (42, y - 9), font.clone()))?;
            row += 1;
        }
    }
    Ok(())
}

/// `label` in lines no wider than `max_px` (by `width_of`), broken between words; a word
/// wider than the line stands alone.
fn wrap_label(label: &str, max_px: u32, width_of: impl Fn(&str) -> u32) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in label.split_whitespace() {
        let candidate = if line.is_empty() {
            word.to_string()
        } else {
            format!("{line} {word}")
        };
        if line.is_empty() || width_of(&candidate) <= max_px {
            line = candidate;
        } else {
            lines.push(std::mem::replace(&mut line, word.to_string()));
        }
    }
    lines.push(line);
    lines
}

/// A tick label without float noise: integers as integers, others to three significant digits.
fn tick_text(value: f64) -> String {
    if value == value.round() && value.abs() < 1e15 {
        format!("{}", value as i64)
    } else {
        let digits = (2 - value.abs().log10().floor() as i32).clamp(0, 6) as usize;
        format!("{value:.digits$}")
    }
}

/// The powers of ten just below `min` and just above `max` (a decade apart at least).
fn decades_around(min: f64, max: f64) -> (f64, f64) {
    let low = 10f64.powf(min.log10().floor());
    let high = 10f64.powf(max.log10().ceil()).max(low * 10.0);
    (low, high)
}

/// "nines" (1 = p90, 2 = p99, 3 = p99.9) as the percentile it stands for.
fn percentile_text(nines: f64) -> String {
    let percent = 100.0 * (1.0 - 10f64.powf(-nines));
    let decimals = (nines.ceil() as i64 - 2).clamp(0, 6) as usize;
    format!("{percent:.decimals$} %")
}

const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

fn register_font() -> Result<(), PlotError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let found = *FONT.get_or_init(|| {
        for candidate in FONT_CANDIDATES {
            if let Ok(bytes) = std::fs::read(candidate) {
                // plotters keeps fonts for the life of the process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    if found {
        Ok(())
    } else {
        Err(PlotError::NoFont(FONT_CANDIDATES.join(", ")))
    }
}

/// Values beyond this magnitude are drawn at it, and NaN too: a diverged run reaches 1e45 m,
/// and a line to such a pixel kept the rasteriser busy for more than ten minutes.
pub const PLOT_CLIP: f64 = 1e6;

/// A value as the plots draw it (see [`PLOT_CLIP`]).
pub fn clipped(value: f64) -> f64 {
    if value.is_nan() {
        PLOT_CLIP
    } else {
        value.clamp(-PLOT_CLIP, PLOT_CLIP)
    }
}

/// What the plots draw of `trajectory.csv`.
struct Series {
    /// Per agent: (t_s, [z, phi, theta, psi, x, y]) in channel order, each value [`clipped`].
    agents: Vec<Vec<(f64, [f64; CHANNELS])>>,
    /// Some value had to be clipped: the captions say so.
    clipped: bool,
}

impl Series {
    /// For each agent, the first agent before it whose curve of `channel` is the same (every
    /// point within a thousandth of the plot's span, which no pixel tells apart), if any.
    fn same_curves(&self, channel: usize) -> Vec<Option<usize>> {
        let of = |a: usize| self.agents[a].iter().map(move |(_, v)| v[channel]);
        let (lo, hi) = range_of(self.agents.iter().flatten().map(|(_, v)| v[channel]));
        let tolerance = 1e-3 * (hi - lo).max(f64::MIN_POSITIVE);
        (0..self.agents.len())
            .map(|agent| {
                (0..agent).find(|&earlier| {
                    self.agents[earlier].len() == self.agents[agent].len()
                        && of(earlier)
                            .zip(of(agent))
                            .all(|(a, b)| (a - b).abs() <= tolerance)
                })
            })
            .collect()
    }

    /// The times of the records (every agent has a point at each).
    fn record_times(&self) -> Vec<f64> {
        self.agents
            .first()
            .map(|a| a.iter().map(|p| p.0).collect())
            .unwrap_or_default()
    }

    /// What a caption adds when values were clipped.
    fn clip_note(&self) -> String {
        if self.clipped {
            format!(" (values beyond +-{PLOT_CLIP:e} or not finite drawn at +-{PLOT_CLIP:e})")
        } else {
            String::new()
        }
    }
}

/// The run in `dir`'s agents over time, from its records ([`records::replay::read_rows`]).
fn read_series(dir: &Path, scenario: &Scenario) -> Result<Series, PlotError> {
    let mut agents: Vec<Vec<(f64, [f64; CHANNELS])>> = Vec::new();
    let mut any_clipped = false;
    for row in records::replay::read_rows(dir, scenario)?.iter().flatten() {
        if agents.len() <= row.agent {
            agents.resize(row.agent + 1, Vec::new());
        }
        let s = &row.state.plant.values;
        // The channels in `control`'s order: z, roll, pitch, yaw, x, y.
        let read = [idx::Z, idx::PHI, idx::THETA, idx::PSI, idx::X, idx::Y].map(|i| s[i]);
        let drawn = read.map(clipped);
        any_clipped |= read.iter().zip(&drawn).any(|(r, d)| r != d);
        agents[row.agent].push((scenario.tick_time_s(row.tick), drawn));
    }
    Ok(Series {
        agents,
        clipped: any_clipped,
    })
}

/// (t_s, a, b, lost) of the run in `dir`'s link events, agents numbered from 1.
fn read_links(
    dir: &Path,
    scenario: &Scenario,
) -> Result<Vec<(f64, usize, usize, bool)>, PlotError> {
    Ok(records::replay::read_link_events(dir, scenario)?
        .into_iter()
        .map(|e| {
            (
                scenario.tick_time_s(e.tick),
                e.agent_a + 1,
                e.agent_b + 1,
                e.lost,
            )
        })
        .collect())
}

fn draw_error(path: &Path) -> impl Fn(DrawError) -> PlotError + '_ {
    move |source| PlotError::Draw {
        path: path.to_path_buf(),
        source,
    }
}

/// In channel order ([`CHANNEL_NAMES`](control::vehicle::CHANNEL_NAMES)).
const CHANNEL_PLOTS: [(&str, &str); CHANNELS] = [
    ("Altitude p_z", "z (m)"),
    ("Roll phi", "phi (rad)"),
    ("Pitch theta", "theta (rad)"),
    ("Yaw psi", "psi (rad)"),
    ("Position p_x", "x (m)"),
    ("Position p_y", "y (m)"),
];

/// Draw every plot of the run in `dir`; returns the files written. A channel that stayed at
/// zero for every agent (and in the reference) is not drawn: an empty figure says nothing.
pub fn draw_run_plots(dir: &Path, scenario: &Scenario) -> Result<RunPlots, PlotError> {
    register_font()?;
    let series = read_series(dir, scenario)?;
    let links = read_links(dir, scenario)?;
    let notes = read_run_notes(&dir.join(SUMMARY_FILE));
    let mut plots = RunPlots::default();
    // A plot not drawn this time must not be mistaken for this run's (one drawn earlier).
    for plot in RunPlot::ALL {
        remove_stale(&RunFile::Plot(plot).path(dir))?;
    }
    for (channel, (title, unit)) in CHANNEL_PLOTS.iter().enumerate() {
        let path = RunFile::Plot(RunPlot::Channel(channel)).path(dir);
        // x and y are channels only in formation flight; otherwise they drift with the
        // attitude and the top view has nothing to say either.
        let position = [channel_index::X, channel_index::Y].contains(&channel);
        if position && scenario.formation.is_none() {
            continue;
        }
        if stayed_at_zero(scenario, &series, channel) {
            plots.flat_channels.push(CHANNEL_NAMES[channel]);
            continue;
        }
        draw_channel(&path, scenario, &series, channel, (title, unit), &notes)
            .map_err(draw_error(&path))?;
        plots.files.push(path);
    }
    let path = RunFile::Plot(RunPlot::AltitudeSnapshots).path(dir);
    draw_snapshots(&path, scenario, &series, &links, &notes).map_err(draw_error(&path))?;
    plots.files.push(path);
    if scenario.formation.is_some() {
        let path = RunFile::Plot(RunPlot::TopView).path(dir);
        draw_top_view(&path, scenario, &series, &links, &notes).map_err(draw_error(&path))?;
        plots.files.push(path);
    }
    Ok(plots)
}

fn remove_stale(path: &Path) -> Result<(), PlotError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(PlotError::Remove {
            path: path.to_path_buf(),
            source: e,
        }),
        _ => Ok(()),
    }
}

/// What [`draw_run_plots`] drew, and the channels it left out because they stayed at zero.
#[derive(Debug, Default)]
pub struct RunPlots {
    pub files: Vec<PathBuf>,
    pub flat_channels: Vec<&'static str>,
}

const CHANNEL_NAMES: [&str; CHANNELS] = ["altitude", "roll", "pitch", "yaw", "x", "y"];

/// What the run's summary.json adds to its plots.
#[derive(Default)]
struct RunNotes {
    /// The simulated times at which an agent process failed (`exited`) and its number, marked
    /// on the channel plots.
    failures: Vec<(f64, usize)>,
    /// " (interrupted at t = ... s)" in every caption of a run Ctrl-C cut short.
    interrupted: String,
}

/// Nothing for a run without a summary.json (its plots are drawn as they are).
fn read_run_notes(path: &Path) -> RunNotes {
    let Some(summary) = std::fs::read_to_string(path)
        .ok()
        .and_then(|text| serde_json::from_str::<Summary>(&text).ok())
    else {
        return RunNotes::default();
    };
    RunNotes {
        failures: summary
            .faults
            .iter()
            .filter(|f| f.kind == FaultKind::Exited)
            .map(|f| (f.sim_t_s, f.agent))
            .collect(),
        interrupted: if summary.interrupted {
            format!(
                " (interrupted at t = {:.1} s of {} s)",
                summary.flown_s(),
                summary.duration_s
            )
        } else {
            String::new()
        },
    }
}

fn stayed_at_zero(scenario: &Scenario, series: &Series, channel: usize) -> bool {
    let tiny = |v: f64| v.abs() < 1e-12;
    series
        .agents
        .iter()
        .flatten()
        .all(|(t, v)| tiny(v[channel]) && tiny(scenario.reference_at(*t)[channel]))
}

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

type TimeChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// A chart over time, 0 to `t_end` seconds, with its mesh drawn.
fn time_chart<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    caption_size: u32,
    t_end: f64,
    (lo, hi): (f64, f64),
    y_desc: &str,
) -> Result<TimeChart<'a, 'b>, DrawError> {
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", caption_size))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .x_label_formatter(&|x| tick_text(*x))
        .y_label_formatter(&|y| tick_text(*y))
        .draw()?;
    Ok(chart)
}

fn draw_channel(
    path: &Path,
    scenario: &Scenario,
    series: &Series,
    channel: usize,
    (title, unit): (&str, &str),
    notes: &RunNotes,
) -> Result<(), DrawError> {
    let failures = &notes.failures;
    let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (data_area, legend_area) = split_legend(&root);
    let samples = series.agents.iter().flatten();
    let t_end = samples
        .clone()
        .map(|(t, _)| *t)
        .fold(0.0, f64::max)
        .max(1e-6);
    let reference: Vec<(f64, f64)> = series
        .agents
        .first()
        .map(|a| {
            a.iter()
                .map(|(t, _)| (*t, scenario.reference_at(*t)[channel]))
                .collect()
        })
        .unwrap_or_default();
    let (lo, hi) = range_of(
        samples
            .map(|(_, v)| v[channel])
            .chain(reference.iter().map(|r| r.1)),
    );
    let caption = format!(
        "{title}: {}{}{}",
        scenario.name,
        notes.interrupted,
        series.clip_note()
    );
    let mut chart = time_chart(&data_area, &caption, 24, t_end, (lo, hi), unit)?;
    let mut legend = Vec::new();
    // A curve drawn over another agent's (followers of a star) would leave a legend line
    // with nothing to show: say whose it hides under.
    let under = series.same_curves(channel);
    for (agent, points) in series.agents.iter().enumerate() {
        let color = Palette99::pick(agent).to_rgba();
        chart.draw_series(LineSeries::new(
            points.iter().map(|(t, v)| (*t, v[channel])),
            color.stroke_width(2),
        ))?;
        let label = match under[agent] {
            Some(earlier) => format!("agent {} (under agent {})", agent + 1, earlier + 1),
            None => format!("agent {}", agent + 1),
        };
        legend.push(LegendEntry::new(label, color, Mark::Line));
    }
    chart.draw_series(LineSeries::new(reference, BLACK.stroke_width(1)))?;
    legend.push(LegendEntry::new(
        "reference r(t)",
        BLACK.to_rgba(),
        Mark::Line,
    ));
    // Where an agent process failed: a dashed grey line across the chart.
    let grey = RGBColor(110, 110, 110).to_rgba();
    for &(t_s, _) in failures.iter() {
        chart.draw_series(DashedLineSeries::new(
            [(t_s, lo), (t_s, hi)],
            6,
            4,
            grey.stroke_width(1),
        ))?;
    }
    if !failures.is_empty() {
        let mut agents: Vec<usize> = failures.iter().map(|&(_, a)| a).collect();
        agents.sort_unstable();
        agents.dedup();
        let agents: Vec<String> = agents.iter().map(ToString::to_string).collect();
        legend.push(LegendEntry::new(
            format!("{} failure(s)", failures.len()),
            grey,
            Mark::Dashed,
        ));
        // The agents on a line of their own: a long soak fails many times.
        legend.push(LegendEntry::new(
            format!("of agent {}", agents.join(", ")),
            WHITE.to_rgba(),
            Mark::Line,
        ));
    }
    draw_legend(&legend_area, &legend)?;
    root.present()?;
    Ok(())
}

/// The snapshot times: nine evenly spaced across the run (the paper's t = 0, 20, ..., 160 s),
/// and the first record after each link's first loss, so that every loss shows (the paper's
/// Figure 9 point, the 4-5 loss at 80.4 s, falls between 80 s and 100 s).
fn snapshot_times(
    duration_s: f64,
    record_times: &[f64],
    links: &[(f64, usize, usize, bool)],
) -> Vec<(f64, String)> {
    const EVEN: usize = 9;
    const MOST: usize = 16;
    let mut times: Vec<(f64, String)> = (0..EVEN)
        .map(|k| (duration_s * k as f64 / (EVEN - 1) as f64, String::new()))
        .collect();
    let mut first_losses: Vec<(f64, usize, usize)> = Vec::new();
    for &(t, a, b, lost) in links {
        if lost && !first_losses.iter().any(|&(_, x, y)| (x, y) == (a, b)) {
            first_losses.push((t, a, b));
        }
    }
    for (t_loss, a, b) in first_losses {
        if times.len() >= MOST {
            break;
        }
        if let Some(&t) = record_times.iter().find(|&&t| t >= t_loss) {
            times.push((t, format!(" ({a}-{b} lost)")));
        }
    }
    merge_same_times(&mut times);
    times
}

/// Sort snapshot times and join the notes of those that fall on the same record.
fn merge_same_times(times: &mut Vec<(f64, String)>) {
    times.sort_by(|x, y| x.0.total_cmp(&y.0));
    times.dedup_by(|later, earlier| {
        let same = (later.0 - earlier.0).abs() < 1e-9;
        if same {
            earlier.1.push_str(&later.1);
        }
        same
    });
}

/// Altitude of every agent at the snapshot times, the links lost at each drawn dashed red.
fn draw_snapshots(
    path: &Path,
    scenario: &Scenario,
    series: &Series,
    links: &[(f64, usize, usize, bool)],
    notes: &RunNotes,
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (data_area, legend_area) = split_legend(&root);
    let n = series.agents.len();
    let record_times = series.record_times();
    let times = snapshot_times(scenario.duration_s, &record_times, links);
    let altitude_at = |agent: usize, t: f64| -> Option<f64> {
        let points = &series.agents[agent];
        points
            .iter()
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|p| p.1[0])
    };
    let (lo, hi) = range_of(series.agents.iter().flatten().map(|(_, v)| v[0]));
    let mut chart = ChartBuilder::on(&data_area)
        .caption(
            format!(
                "Altitude snapshots, lost links dashed red: {}{}{}",
                scenario.name,
                notes.interrupted,
                series.clip_note()
            ),
            ("sans-serif", 24),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.5..(n as f64 + 0.5), lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("agent")
        .y_desc("z (m)")
        .y_label_formatter(&|y| tick_text(*y))
        .x_labels((n + 1).min(21))
        // Agents are whole numbers: no tick between two of them.
        .x_label_formatter(&|x| {
            if (x - x.round()).abs() < 1e-6 {
                format!("{}", x.round() as i64)
            } else {
                String::new()
            }
        })
        .draw()?;
    let mut legend = Vec::new();
    for (k, (t, note)) in times.iter().enumerate() {
        let t = *t;
        let color = Palette99::pick(k).to_rgba();
        let points: Vec<(f64, f64)> = (0..n)
            .filter_map(|a| altitude_at(a, t).map(|z| ((a + 1) as f64, z)))
            .collect();
        chart.draw_series(LineSeries::new(points.clone(), color.stroke_width(1)))?;
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        legend.push(LegendEntry::new(
            format!("t = {} s{note}", tick_text((t * 10.0).round() / 10.0)),
            color,
            Mark::Dot,
        ));
        for (a, b) in lost_at(scenario, links, t) {
            if let (Some(za), Some(zb)) = (altitude_at(a - 1, t), altitude_at(b - 1, t)) {
                chart.draw_series(DashedLineSeries::new(
                    [(a as f64, za), (b as f64, zb)],
                    8,
                    5,
                    RED.stroke_width(2),
                ))?;
            }
        }
    }
    legend.push(LegendEntry::new("link lost", RED.to_rgba(), Mark::Dashed));
    draw_legend(&legend_area, &legend)?;
    root.present()?;
    Ok(())
}

/// The times the top view draws the formation at: the start, a second before and a few
/// seconds after each shape change, the first record after each link's first loss, and the end.
fn formation_times(
    scenario: &Scenario,
    record_times: &[f64],
    links: &[(f64, usize, usize, bool)],
) -> Vec<(f64, String)> {
    let end = record_times.last().copied().unwrap_or(0.0);
    let mut wanted: Vec<(f64, String)> = vec![(0.0, " (start)".to_string()), (end, String::new())];
    let changes = scenario
        .formation
        .iter()
        .flat_map(|f| f.schedule.shapes()[1..].iter())
        .map(|(tick, _)| scenario.tick_time_s(*tick));
    for (k, t) in changes.enumerate() {
        let shape = k + 2;
        wanted.push((t - 1.0, format!(" (shape {shape} next)")));
        wanted.push((t + 10.0, format!(" (shape {shape}, 10 s on)")));
    }
    if scenario
        .formation
        .iter()
        .all(|f| f.schedule.shapes().len() == 1)
    {
        for k in 1..4 {
            wanted.push((end * k as f64 / 4.0, String::new()));
        }
    }
    // Each link's first loss, those of one instant on one line.
    let mut losses: Vec<(f64, Vec<String>)> = Vec::new();
    let mut seen: Vec<(usize, usize)> = Vec::new();
    for &(t, a, b, lost) in links {
        if !lost || seen.contains(&(a, b)) {
            continue;
        }
        seen.push((a, b));
        match losses.iter_mut().find(|(at, _)| (*at - t).abs() < 1e-9) {
            Some((_, pairs)) => pairs.push(format!("{a}-{b}")),
            None => losses.push((t, vec![format!("{a}-{b}")])),
        }
    }
    for (t, pairs) in losses {
        wanted.push((t, format!(" ({} lost)", pairs.join(", "))));
    }
    let mut times: Vec<(f64, String)> = wanted
        .into_iter()
        .filter_map(|(t, note)| {
            let at = record_times
                .iter()
                .copied()
                .find(|&r| r >= t.clamp(0.0, end))?;
            Some((at, note))
        })
        .collect();
    merge_same_times(&mut times);
    times
}

/// The x and y ranges of a chart of `area` pixels, the narrower widened so that one metre is
/// as long on both axes.
fn one_scale(
    (x_lo, x_hi): (f64, f64),
    (y_lo, y_hi): (f64, f64),
    (width, height): (u32, u32),
) -> (f64, f64, f64, f64) {
    let aspect =
        f64::from(width.saturating_sub(80).max(1)) / f64::from(height.saturating_sub(90).max(1));
    let (x_span, y_span) = (x_hi - x_lo, y_hi - y_lo);
    if x_span / y_span < aspect {
        let grow = (y_span * aspect - x_span) / 2.0;
        (x_lo - grow, x_hi + grow, y_lo, y_hi)
    } else {
        let grow = (x_span / aspect - y_span) / 2.0;
        (x_lo, x_hi, y_lo - grow, y_hi + grow)
    }
}

/// The links (pairs of agent ids) lost at `t`, from the link events up to then.
fn links_down_at(links: &[(f64, usize, usize, bool)], t: f64) -> Vec<(usize, usize)> {
    let mut down: Vec<(usize, usize)> = Vec::new();
    for &(_, a, b, lost) in links.iter().filter(|e| e.0 <= t) {
        down.retain(|&pair| pair != (a, b));
        if lost {
            down.push((a, b));
        }
    }
    down
}

/// The links lost at `t` (pairs of agent ids): those the graph in force then has whose last
/// event at or before `t` was a loss. A link a topology switch removed on purpose is not lost.
fn lost_at(
    scenario: &Scenario,
    links: &[(f64, usize, usize, bool)],
    t: f64,
) -> Vec<(usize, usize)> {
    let graph = scenario
        .graphs
        .at((t * scenario.loop_rate_hz).round() as u64);
    let in_graph = graph.link_pairs();
    links_down_at(links, t)
        .into_iter()
        .filter(|&(a, b)| in_graph.contains(&(a - 1, b - 1)))
        .collect()
}

/// A top view's chart: x and y in metres.
type TopChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Every agent's path in x-y, faint; their legend lines.
fn draw_paths(chart: &mut TopChart, series: &Series) -> Result<Vec<LegendEntry>, DrawError> {
    let (x, y) = (channel_index::X, channel_index::Y);
    let mut legend = Vec::new();
    for (agent, points) in series.agents.iter().enumerate() {
        let color = Palette99::pick(agent).to_rgba();
        chart.draw_series(LineSeries::new(
            points.iter().map(|(_, v)| (v[x], v[y])),
            color.mix(0.5).stroke_width(1),
        ))?;
        legend.push(LegendEntry::new(
            format!("agent {} path", agent + 1),
            color,
            Mark::Line,
        ));
    }
    Ok(legend)
}

/// Formation flight seen from above: every agent's path in x-y, and the formation at chosen
/// times (each agent a dot, the graph's links joining them, lost ones dashed red), on axes of
/// one scale so that the shape is not distorted.
fn draw_top_view(
    path: &Path,
    scenario: &Scenario,
    series: &Series,
    links: &[(f64, usize, usize, bool)],
    notes: &RunNotes,
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (data_area, legend_area) = split_legend(&root);
    let (x, y) = (channel_index::X, channel_index::Y);
    let (x_lo, x_hi, y_lo, y_hi) = one_scale(
        range_of(series.agents.iter().flatten().map(|(_, v)| v[x])),
        range_of(series.agents.iter().flatten().map(|(_, v)| v[y])),
        data_area.dim_in_pixel(),
    );
    let mut chart = ChartBuilder::on(&data_area)
        .caption(
            format!(
                "Top view, the formation at chosen times: {}{}{}",
                scenario.name,
                notes.interrupted,
                series.clip_note()
            ),
            ("sans-serif", 24),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&|v| tick_text(*v))
        .y_label_formatter(&|v| tick_text(*v))
        .draw()?;
    let mut legend = draw_paths(&mut chart, series)?;
    let record_times = series.record_times();
    let position_at = |agent: usize, t: f64| -> Option<(f64, f64)> {
        series.agents[agent]
            .iter()
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|p| (p.1[x], p.1[y]))
    };
    // Each drawn time its own colour for the formation's links, its legend line and its label;
    // the agents keep theirs (their dots and paths).
    let agent_count = series.agents.len();
    for (k, (t, note)) in formation_times(scenario, &record_times, links)
        .into_iter()
        .enumerate()
    {
        let shade = Palette99::pick(agent_count + k).to_rgba();
        let tick = (t * scenario.loop_rate_hz).round() as u64;
        let graph = scenario.graphs.at(tick);
        let down = lost_at(scenario, links, t);
        for (a, b) in graph.link_pairs() {
            let (Some(pa), Some(pb)) = (position_at(a, t), position_at(b, t)) else {
                continue;
            };
            if down.contains(&(a + 1, b + 1)) {
                chart.draw_series(DashedLineSeries::new([pa, pb], 6, 4, RED.stroke_width(2)))?;
            } else {
                chart.draw_series(LineSeries::new([pa, pb], shade.stroke_width(2)))?;
            }
        }
        let dots: Vec<(usize, (f64, f64))> = (0..series.agents.len())
            .filter_map(|a| position_at(a, t).map(|p| (a, p)))
            .collect();
        chart.draw_series(
            dots.iter()
                .map(|&(a, p)| Circle::new(p, 4, Palette99::pick(a).to_rgba().filled())),
        )?;
        if let Some(&(_, p)) = dots.first() {
            // Each time's label a line below the one before: formations drawn on top of each
            // other keep their labels apart.
            let label = format!("{} s", tick_text((t * 10.0).round() / 10.0));
            chart.draw_series(std::iter::once(
                EmptyElement::at(p)
                    + Text::new(
                        label,
                        (6, 4 + 15 * k as i32),
                        ("sans-serif", 14).into_font().color(&shade),
                    ),
            ))?;
        }
        legend.push(LegendEntry::new(
            format!("t = {} s{note}", tick_text((t * 10.0).round() / 10.0)),
            shade,
            Mark::Line,
        ));
    }
    legend.push(LegendEntry::new("link lost", RED.to_rgba(), Mark::Dashed));
    draw_legend(&legend_area, &legend)?;
    root.present()?;
    Ok(())
}

/// Latency percentile distributions side by side: x in "nines" (1 = p90, 2 = p99, 3 = p99.9),
/// y in microseconds on a log scale.
pub fn draw_percentile_plot(
    path: &Path,
    title: &str,
    series: &[(String, &hdrhistogram::Histogram<u64>)],
) -> Result<(), PlotError> {
    register_font()?;
    let draw = || -> Result<(), DrawError> {
        let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let (data_area, legend_area) = split_legend(&root);
        let curves: Vec<Vec<(f64, f64)>> = series
            .iter()
            .map(|(_, h)| {
                h.iter_quantiles(4)
                    .map(|v| {
                        let q = v.quantile_iterated_to().min(0.999_999);
                        (
                            -(1.0 - q).log10(),
                            (v.value_iterated_to() as f64 / 1000.0).max(0.01),
                        )
                    })
                    .collect()
            })
            .collect();
        let (lo, hi) = curves
            .iter()
            .flatten()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        let (lo, hi) = if lo.is_finite() {
            (lo * 0.8, hi * 1.25)
        } else {
            (0.01, 1.0)
        };
        // Cut at the data: n samples resolve percentiles up to log10(n) nines; past that a
        // curve is only its maximum, drawn at the cut.
        let fewest = series
            .iter()
            .map(|(_, h)| h.len())
            .min()
            .unwrap_or(10)
            .max(10);
        let nines = (fewest as f64).log10().ceil().clamp(1.0, 6.0);
        let curves: Vec<Vec<(f64, f64)>> = curves
            .into_iter()
            .map(|curve| curve.into_iter().map(|(x, y)| (x.min(nines), y)).collect())
            .collect();
        let mut chart = ChartBuilder::on(&data_area)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..nines, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("percentile")
            .x_labels(nines as usize + 1)
            .x_label_formatter(&|n| percentile_text(*n))
            .y_desc("round trip (us)")
            .y_labels(12)
            .y_label_formatter(&|v| tick_text(*v))
            .draw()?;
        let mut legend = Vec::new();
        for (i, ((name, _), curve)) in series.iter().zip(curves).enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart.draw_series(LineSeries::new(curve, color.stroke_width(2)))?;
            legend.push(LegendEntry::new(name.clone(), color, Mark::Line));
        }
        draw_legend(&legend_area, &legend)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(draw_error(path))
}

/// How many points of `series` lie below a log axis's foot `y_min` (or are not numbers).
fn below_axis(series: &[(String, Vec<(f64, f64)>)], y_min: f64) -> usize {
    series
        .iter()
        .flat_map(|(_, p)| p.iter())
        .filter(|p| p.1 < y_min || p.1.is_nan())
        .count()
}

/// Lines of (x, y) points, y on a log scale, e.g. a figure against fleet size; `markers` are
/// labelled vertical lines (a predicted limit).
pub fn draw_xy_plot(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>)],
    markers: &[(f64, String)],
) -> Result<(), PlotError> {
    register_font()?;
    let draw = || -> Result<(), DrawError> {
        let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let (data_area, legend_area) = split_legend(&root);
        let points = series.iter().flat_map(|(_, p)| p.iter());
        let x_max = points
            .clone()
            .map(|p| p.0)
            .chain(markers.iter().map(|m| m.0))
            .fold(1.0, f64::max)
            * 1.05;
        // Whole decades: a log axis that spans no power of ten draws no label at all (a sweep
        // between 140 and 640 us had an unlabelled y axis).
        let y_max = points.clone().map(|p| p.1).fold(0.1, f64::max);
        let y_min = points
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .clamp(0.01, y_max);
        let (y_min, y_max) = decades_around(y_min, y_max);
        let mut chart = ChartBuilder::on(&data_area)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_max, (y_min..y_max).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .x_label_formatter(&|x| tick_text(*x))
            // A log axis within one decade gets one label unless asked for more.
            .y_labels(12)
            .y_label_formatter(&|v| tick_text(*v))
            .draw()?;
        let mut legend = Vec::new();
        for (i, (name, points)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart.draw_series(LineSeries::new(
                points.iter().copied(),
                color.stroke_width(2),
            ))?;
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
            legend.push(LegendEntry::new(name.clone(), color, Mark::Line));
        }
        for (x, label) in markers {
            let x = *x;
            chart.draw_series(LineSeries::new(
                [(x, y_min), (x, y_max)],
                BLACK.stroke_width(2),
            ))?;
            legend.push(LegendEntry::new(label.clone(), BLACK.to_rgba(), Mark::Line));
        }
        // A log axis has a foot: what lies below it (a spread of 0, or of a micrometre) is
        // drawn on it, and said so.
        let below = below_axis(series, y_min);
        if below > 0 {
            legend.push(LegendEntry::new(
                format!("{below} below {} drawn on the axis", tick_text(y_min)),
                BLACK.to_rgba(),
                Mark::Dot,
            ));
        }
        draw_legend(&legend_area, &legend)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(draw_error(path))
}

/// Altitude of every agent of two runs on one plot (A in blues, B in reds), with each run's
/// reference: `coordinator compare --plot`.
pub fn draw_compare_plot(
    path: &Path,
    runs: [(&Path, &str, &Scenario); 2],
) -> Result<(), PlotError> {
    register_font()?;
    let mut series = Vec::with_capacity(2);
    for (dir, _, scenario) in &runs {
        series.push(read_series(dir, scenario)?);
    }
    draw_compare(path, &runs, &series).map_err(draw_error(path))
}

fn draw_compare(
    path: &Path,
    runs: &[(&Path, &str, &Scenario); 2],
    series: &[Series],
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (data_area, legend_area) = split_legend(&root);
    let samples = series.iter().flat_map(|s| s.agents.iter().flatten());
    let t_end = samples
        .clone()
        .map(|(t, _)| *t)
        .fold(0.0, f64::max)
        .max(1e-6);
    let references: Vec<Vec<(f64, f64)>> = series
        .iter()
        .zip(runs)
        .map(|(s, (_, _, scenario))| {
            s.agents
                .first()
                .map(|a| {
                    a.iter()
                        .map(|(t, _)| (*t, scenario.reference_at(*t)[0]))
                        .collect()
                })
                .unwrap_or_default()
        })
        .collect();
    let (lo, hi) = range_of(
        samples
            .map(|(_, v)| v[0])
            .chain(references.iter().flatten().map(|r| r.1)),
    );
    let caption = format!("altitude: {} (blue) vs {} (red)", runs[0].1, runs[1].1);
    let mut chart = time_chart(&data_area, &caption, 22, t_end, (lo, hi), "z (m)")?;
    let mut legend = Vec::new();
    for (run, (s, (_, label, _))) in series.iter().zip(runs).enumerate() {
        let agents = s.agents.len().max(1);
        for (agent, points) in s.agents.iter().enumerate() {
            // Shades from dark to light, blue for A and red for B.
            let shade = (60 + 150 * agent / agents) as u8;
            let color = if run == 0 {
                RGBColor(0, shade / 2, 255 - shade / 3)
            } else {
                RGBColor(255 - shade / 3, shade / 3, 0)
            };
            chart.draw_series(LineSeries::new(
                points.iter().map(|(t, v)| (*t, v[0])),
                color.stroke_width(2),
            ))?;
            if agent == 0 {
                legend.push(LegendEntry::new(
                    format!("{label}: agents 1-{}", s.agents.len()),
                    color.to_rgba(),
                    Mark::Line,
                ));
            }
        }
    }
    for (run, reference) in references.into_iter().enumerate() {
        let color = if run == 0 {
            BLACK
        } else {
            RGBColor(120, 120, 120)
        };
        chart.draw_series(LineSeries::new(reference, color.stroke_width(1)))?;
        legend.push(LegendEntry::new(
            format!("reference of {}", runs[run].1),
            color.to_rgba(),
            Mark::Line,
        ));
    }
    draw_legend(&legend_area, &legend)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_a_switch_removed_is_not_drawn_as_lost() {
        // A ring of three that becomes a path at 1 s: the 1-3 link goes on purpose.
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("switch.toml");
        let text = "duration_s = 2.0\n[topology]\npreset = \"ring\"\n\
                    [[topology.switch]]\nat_s = 1.0\npreset = \"path\"\n\
                    [gains]\nk = [2.0, 2.0]\nf = 0.01\n\
                    [[agents]]\nid = 1\n[[agents]]\nid = 2\nposition_m = [1.0, 0.0, 0.0]\n\
                    [[agents]]\nid = 3\nposition_m = [2.0, 0.0, 0.0]\n";
        std::fs::write(&path, text).expect("scenario");
        let scenario = Scenario::load(&path).expect("valid scenario");
        // Both go down at 1 s (links.csv names the first's cause topology, the second's range).
        let events = [(1.0, 1, 3, true), (1.0, 2, 3, true)];
        assert_eq!(lost_at(&scenario, &events, 1.5), [(2, 3)]);
        // Before the switch the ring has the 1-3 link: lost then, it is drawn lost.
        let early = [(0.5, 1, 3, true)];
        assert_eq!(lost_at(&scenario, &early, 0.75), [(1, 3)]);
        assert!(lost_at(&scenario, &events, 0.5).is_empty());
    }

    #[test]
    fn points_below_a_log_axis_are_counted() {
        let series = vec![(
            "spread".to_string(),
            vec![(0.0, 0.0), (1.0, 5.0), (2.0, 1e-6)],
        )];
        assert_eq!(below_axis(&series, 0.01), 2);
        assert_eq!(below_axis(&series, 1e-9), 1);
    }

    #[test]
    fn a_curve_under_another_agents_is_named() {
        let curve = |z: f64| {
            (0..5)
                .map(|i| (i as f64, [z + i as f64, 0.0, 0.0, 0.0, 0.0, 0.0]))
                .collect()
        };
        let series = Series {
            agents: vec![curve(0.0), curve(10.0), curve(10.0), curve(3.0)],
            clipped: false,
        };
        assert_eq!(series.same_curves(0), [None, None, Some(1), None]);
        // Every agent's roll is 0: each lies under agent 1's.
        assert_eq!(series.same_curves(1), [None, Some(0), Some(0), Some(0)]);
    }

    #[test]
    fn legend_labels_wrap_between_words_to_the_column() {
        // One pixel per character.
        let width = |text: &str| text.len() as u32;
        assert_eq!(
            wrap_label("t = 12.5 s (shape change)", 12, width),
            ["t = 12.5 s", "(shape", "change)"]
        );
        assert_eq!(wrap_label("agent 1", 12, width), ["agent 1"]);
        assert_eq!(
            wrap_label("unbreakable-word here", 5, width),
            ["unbreakable-word", "here"]
        );
    }

    #[test]
    fn a_log_axis_spans_whole_decades() {
        assert_eq!(decades_around(138.7, 640.2), (100.0, 1000.0));
        assert_eq!(decades_around(20.0, 4000.0), (10.0, 10_000.0));
        assert_eq!(
            decades_around(100.0, 100.0),
            (100.0, 1000.0),
            "one value: one decade"
        );
    }

    #[test]
    fn tick_labels_carry_no_float_noise() {
        assert_eq!(tick_text(80.0), "80");
        assert_eq!(tick_text(0.1 + 0.2), "0.300");
        assert_eq!(tick_text(250.0), "250");
        assert_eq!(percentile_text(2.0), "99 %");
        assert_eq!(percentile_text(3.0), "99.9 %");
    }

    #[test]
    fn snapshots_include_the_first_record_after_each_first_loss() {
        let records: Vec<f64> = (0..=1600).map(|k| k as f64 / 10.0).collect();
        let links = [
            (80.441, 4, 5, true),
            (92.5, 4, 5, false),
            (95.0, 4, 5, true),
        ];
        let times = snapshot_times(160.0, &records, &links);
        let values: Vec<f64> = times.iter().map(|t| t.0).collect();
        assert_eq!(values.len(), 10, "{values:?}");
        assert!(values.contains(&80.5) && values.contains(&80.0) && values.contains(&100.0));
        assert!(times.iter().any(|t| t.1 == " (4-5 lost)"));
    }
}
