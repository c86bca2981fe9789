//! PNG plots of a run, drawn from its `trajectory.csv` and `links.csv`: each channel against
//! time with the reference (the paper's Figures 5-8), and altitude snapshots with the lost
//! links marked (Figures 9-10).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use scenario::Scenario;

use crate::records::{LINKS_FILE, TRAJECTORY_FILE};

/// Why the plots of a run could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("no TrueType font found (looked for {0}); install fonts-dejavu-core")]
    NoFont(String),
    #[error("drawing {}: {source}", path.display())]
    Draw { path: PathBuf, source: DrawError },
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

/// The columns of `trajectory.csv` the plots use.
struct Series {
    /// Per agent: (t_s, [z, phi, theta, psi]), each value [`clipped`].
    agents: Vec<Vec<(f64, [f64; 4])>>,
    /// Some value had to be clipped: the captions say so.
    clipped: bool,
}

impl Series {
    /// What a caption adds when values were clipped.
    fn clip_note(&self) -> String {
        if self.clipped {
            format!(" (values beyond +-{PLOT_CLIP:e} or not finite drawn at +-{PLOT_CLIP:e})")
        } else {
            String::new()
        }
    }
}

fn read_trajectory(path: &Path) -> Result<Series, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlotError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| PlotError::Parse {
                path: path.to_path_buf(),
                line: 1,
                message: format!("no column `{name}`"),
            })
    };
    let cols = [
        column("t_s")?,
        column("agent")?,
        column("z_m")?,
        column("phi_rad")?,
        column("theta_rad")?,
        column("psi_rad")?,
    ];
    let mut agents: Vec<Vec<(f64, [f64; 4])>> = Vec::new();
    let mut any_clipped = false;
    for (number, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let value = |c: usize| -> Result<f64, PlotError> {
            fields
                .get(c)
                .and_then(|f| f.parse::<f64>().ok())
                .ok_or_else(|| PlotError::Parse {
                    path: path.to_path_buf(),
                    line: number + 2,
                    message: format!("bad value in column {}", c + 1),
                })
        };
        let agent = value(cols[1])? as usize;
        if agent == 0 {
            continue;
        }
        if agents.len() < agent {
            agents.resize(agent, Vec::new());
        }
        let read = [
            value(cols[2])?,
            value(cols[3])?,
            value(cols[4])?,
            value(cols[5])?,
        ];
        let drawn = read.map(clipped);
        any_clipped |= read.iter().zip(&drawn).any(|(r, d)| r != d);
        agents[agent - 1].push((value(cols[0])?, drawn));
    }
    Ok(Series {
        agents,
        clipped: any_clipped,
    })
}

/// (t_s, a, b, lost) from `links.csv`.
fn read_links(path: &Path) -> Result<Vec<(f64, usize, usize, bool)>, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlotError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut events = Vec::new();
    for (number, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let parsed = (|| {
            Some((
                f.first()?.parse().ok()?,
                f.get(1)?.parse().ok()?,
                f.get(2)?.parse().ok()?,
                *f.get(3)? == "lost",
            ))
        })();
        events.push(parsed.ok_or_else(|| PlotError::Parse {
            path: path.to_path_buf(),
            line: number + 1,
            message: "expected t_s,agent_a,agent_b,event".to_string(),
        })?);
    }
    Ok(events)
}

fn draw_error(path: &Path) -> impl Fn(DrawError) -> PlotError + '_ {
    move |source| PlotError::Draw {
        path: path.to_path_buf(),
        source,
    }
}

const CHANNEL_PLOTS: [(&str, &str, &str); 4] = [
    ("altitude.png", "Altitude p_z", "z (m)"),
    ("roll.png", "Roll phi", "phi (rad)"),
    ("pitch.png", "Pitch theta", "theta (rad)"),
    ("yaw.png", "Yaw psi", "psi (rad)"),
];

/// Draw every plot of the run in `dir`; returns the files written.
pub fn draw_run_plots(dir: &Path, scenario: &Scenario) -> Result<Vec<PathBuf>, PlotError> {
    register_font()?;
    let series = read_trajectory(&dir.join(TRAJECTORY_FILE))?;
    let links = read_links(&dir.join(LINKS_FILE))?;
    let mut written = Vec::new();
    for (channel, (file, title, unit)) in CHANNEL_PLOTS.iter().enumerate() {
        let path = dir.join(file);
        draw_channel(&path, scenario, &series, channel, title, unit).map_err(draw_error(&path))?;
        written.push(path);
    }
    let path = dir.join("altitude_snapshots.png");
    draw_snapshots(&path, scenario, &series, &links).map_err(draw_error(&path))?;
    written.push(path);
    Ok(written)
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
        .draw()?;
    Ok(chart)
}

fn draw_channel(
    path: &Path,
    scenario: &Scenario,
    series: &Series,
    channel: usize,
    title: &str,
    unit: &str,
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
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
    let caption = format!("{title}: {}{}", scenario.name, series.clip_note());
    let mut chart = time_chart(&root, &caption, 24, t_end, (lo, hi), unit)?;
    for (agent, points) in series.agents.iter().enumerate() {
        let color = Palette99::pick(agent).to_rgba();
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|(t, v)| (*t, v[channel])),
                color.stroke_width(2),
            ))?
            .label(format!("agent {}", agent + 1))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .draw_series(LineSeries::new(reference, BLACK.stroke_width(1)))?
        .label("reference r(t)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Altitude of every agent at nine evenly spaced times (the paper's t = 0, 20, ..., 160 s),
/// lost links drawn in red.
fn draw_snapshots(
    path: &Path,
    scenario: &Scenario,
    series: &Series,
    links: &[(f64, usize, usize, bool)],
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let n = series.agents.len();
    let snapshot_count = 9;
    let times: Vec<f64> = (0..snapshot_count)
        .map(|k| scenario.duration_s * k as f64 / (snapshot_count - 1) as f64)
        .collect();
    let altitude_at = |agent: usize, t: f64| -> Option<f64> {
        let points = &series.agents[agent];
        points
            .iter()
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|p| p.1[0])
    };
    let (lo, hi) = range_of(series.agents.iter().flatten().map(|(_, v)| v[0]));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Altitude snapshots, lost links in red: {}{}",
                scenario.name,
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
        .x_labels(n.min(20))
        .draw()?;
    for (k, &t) in times.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let points: Vec<(f64, f64)> = (0..n)
            .filter_map(|a| altitude_at(a, t).map(|z| ((a + 1) as f64, z)))
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(1)))?
            .label(format!("t = {t:.0} s"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        // A link is down at t if its last event at or before t was a loss.
        let mut down: Vec<(usize, usize)> = Vec::new();
        for &(event_t, a, b, lost) in links.iter().filter(|e| e.0 <= t) {
            down.retain(|&pair| pair != (a, b));
            if lost {
                down.push((a, b));
            }
            let _ = event_t;
        }
        for (a, b) in down {
            if let (Some(za), Some(zb)) = (altitude_at(a - 1, t), altitude_at(b - 1, t)) {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(a as f64, za), (b as f64, zb)],
                    RED.stroke_width(4),
                )))?;
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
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
        let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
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
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..6.0, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("percentile (nines: 1 = p90, 2 = p99, 3 = p99.9, 4 = p99.99)")
            .y_desc("microseconds")
            .draw()?;
        for (i, ((name, _), curve)) in series.iter().zip(curves).enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(curve, color.stroke_width(2)))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(draw_error(path))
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
        let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let points = series.iter().flat_map(|(_, p)| p.iter());
        let x_max = points
            .clone()
            .map(|p| p.0)
            .chain(markers.iter().map(|m| m.0))
            .fold(1.0, f64::max)
            * 1.05;
        let y_max = points.clone().map(|p| p.1).fold(0.1, f64::max) * 1.5;
        let y_min = points
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .clamp(0.01, y_max)
            * 0.7;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_max, (y_min..y_max).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .draw()?;
        for (i, (name, points)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(2),
                ))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        }
        for (x, label) in markers {
            let x = *x;
            chart
                .draw_series(LineSeries::new(
                    [(x, y_min), (x, y_max)],
                    BLACK.stroke_width(2),
                ))?
                .label(label.clone())
                .legend(move |(lx, ly)| {
                    PathElement::new(vec![(lx, ly), (lx + 20, ly)], BLACK.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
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
    for (dir, _, _) in &runs {
        series.push(read_trajectory(&dir.join(TRAJECTORY_FILE))?);
    }
    draw_compare(path, &runs, &series).map_err(draw_error(path))
}

fn draw_compare(
    path: &Path,
    runs: &[(&Path, &str, &Scenario); 2],
    series: &[Series],
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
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
    let mut chart = time_chart(&root, &caption, 22, t_end, (lo, hi), "z (m)")?;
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
            let series = chart.draw_series(LineSeries::new(
                points.iter().map(|(t, v)| (*t, v[0])),
                color.stroke_width(2),
            ))?;
            if agent == 0 {
                series
                    .label(format!("{label}: agents 1-{}", s.agents.len()))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
        }
    }
    for (run, reference) in references.into_iter().enumerate() {
        let color = if run == 0 {
            BLACK
        } else {
            RGBColor(120, 120, 120)
        };
        chart
            .draw_series(LineSeries::new(reference, color.stroke_width(1)))?
            .label(format!("reference of {}", runs[run].1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
