//! Figures: the mean payoff curve (the paper's Figures 9 and 11) and the trajectories of one
//! episode (Figures 8 and 10), as PNG or SVG by the file's extension.
//!
//! Shell code: it writes files. The font is embedded (DejaVu Sans, see `assets/`), so plotting
//! needs no system fonts and works the same in the slim Docker image.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use proto::{Role, ScenarioSpec};

use crate::policies::Trajectory;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// A figure could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The file name has no `.png` or `.svg` extension.
    #[error("cannot tell the image format of {0}: use a .png or .svg file name")]
    Format(String),
    /// Drawing or writing failed.
    #[error("drawing {path} failed: {message}")]
    Draw { path: String, message: String },
}

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a valid TrueType font compiled into the binary; failure is impossible
        // short of a corrupted build, in which case plots would show no text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Renders with the backend the extension of `path` asks for.
fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
    draw_svg: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(), PlotError> {
    register_font();
    let name = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let result = match ext.as_deref() {
        Some("png") => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw(&root).and_then(|_| root.present().map_err(|e| e.to_string()))
        }
        Some("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw_svg(&root).and_then(|_| root.present().map_err(|e| e.to_string()))
        }
        _ => return Err(PlotError::Format(name)),
    };
    result.map_err(|message| PlotError::Draw {
        path: name,
        message,
    })
}

/// Renders a PNG in memory: for figures that are stored rather than written (a job's plots).
fn png(
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<Vec<u8>, PlotError> {
    use image::ImageEncoder;
    register_font();
    let failed = |message: String| PlotError::Draw {
        path: "a figure in memory".into(),
        message,
    };
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw(&root)
            .and_then(|_| root.present().map_err(|e| e.to_string()))
            .map_err(failed)?;
    }
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&rgb, size.0, size.1, image::ColorType::Rgb8)
        .map_err(|e| failed(e.to_string()))?;
    Ok(out)
}

/// What a payoff figure shows.
pub struct CurvePlot<'a> {
    pub title: &'a str,
    /// Mean test payoff per epoch.
    pub mean: &'a [f64],
    /// Standard error per epoch (drawn as a band).
    pub stderr: &'a [f64],
    /// The optimal payoff from the test starts, drawn as a dashed line.
    pub optimal: Option<f64>,
}

/// Draws the mean payoff per epoch with its standard-error band and the optimal payoff.
pub fn payoff_curve(path: &Path, plot: &CurvePlot<'_>) -> Result<(), PlotError> {
    render(
        path,
        (900, 560),
        |r| draw_curve(r, plot),
        |r| draw_curve(r, plot),
    )
}

/// [`payoff_curve`] as PNG bytes.
pub fn payoff_curve_png(plot: &CurvePlot<'_>) -> Result<Vec<u8>, PlotError> {
    png((900, 560), |r| draw_curve(r, plot))
}

fn draw_curve<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    p: &CurvePlot<'_>,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let n = p.mean.len().max(1);
    let top = p
        .mean
        .iter()
        .zip(p.stderr)
        .map(|(m, s)| m + s)
        .chain(p.optimal)
        .fold(1.0f64, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(p.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(1f64..n as f64, 0f64..top)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("mean test payoff")
        .draw()
        .map_err(err)?;
    let band: Vec<(f64, f64)> = p
        .mean
        .iter()
        .zip(p.stderr)
        .enumerate()
        .map(|(e, (m, s))| ((e + 1) as f64, m + s))
        .chain(
            p.mean
                .iter()
                .zip(p.stderr)
                .enumerate()
                .rev()
                .map(|(e, (m, s))| ((e + 1) as f64, (m - s).max(0.0))),
        )
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(band, BLUE.mix(0.18))))
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            p.mean.iter().enumerate().map(|(e, &m)| ((e + 1) as f64, m)),
            BLUE.stroke_width(2),
        ))
        .map_err(err)?
        .label("learned (mean of trials, band: standard error)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    if let Some(o) = p.optimal {
        chart
            .draw_series(DashedLineSeries::new(
                vec![(1.0, o), (n as f64, o)],
                8,
                6,
                RED.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("optimal (Apollonius) {o:.2}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// What a trajectory figure shows.
pub struct TrajectoryPlot<'a> {
    pub title: &'a str,
    pub scenario: &'a ScenarioSpec,
    pub trajectory: &'a Trajectory,
    /// Optimal play from the same starts, drawn dashed for comparison.
    pub optimal: Option<&'a Trajectory>,
}

/// Draws the arena, the territory, every player's path and the guards' capture radius at the end.
pub fn trajectories(path: &Path, plot: &TrajectoryPlot<'_>) -> Result<(), PlotError> {
    render(
        path,
        (760, 800),
        |r| draw_paths(r, plot),
        |r| draw_paths(r, plot),
    )
}

/// [`trajectories`] as PNG bytes.
pub fn trajectories_png(plot: &TrajectoryPlot<'_>) -> Result<Vec<u8>, PlotError> {
    png((760, 800), |r| draw_paths(r, plot))
}

fn circle(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=96)
        .map(|k| {
            let a = k as f64 / 96.0 * std::f64::consts::TAU;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

fn colour(role: Role, k: usize) -> RGBColor {
    const GUARDS: [RGBColor; 4] = [
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(23, 190, 207),
    ];
    const INVADERS: [RGBColor; 3] = [
        RGBColor(214, 39, 40),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
    ];
    match role {
        Role::Guard => GUARDS[k % GUARDS.len()],
        Role::Invader => INVADERS[k % INVADERS.len()],
    }
}

fn draw_paths<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    p: &TrajectoryPlot<'_>,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let s = p.scenario;
    let a = s.arena;
    let mut chart = ChartBuilder::on(root)
        .caption(p.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(40)
        .build_cartesian_2d(a.x_min..a.x_max, a.y_min..a.y_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x")
        .y_desc("y")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    let t = s.territory;
    chart
        .draw_series(std::iter::once(Polygon::new(
            circle(t.center[0], t.center[1], t.radius),
            GREEN.mix(0.25),
        )))
        .map_err(err)?
        .label("territory")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], GREEN.mix(0.25).filled()));
    let mut counts = [0usize; 2];
    for (slot, player) in s.players.iter().enumerate() {
        let k = match player.role {
            Role::Guard => 0,
            Role::Invader => 1,
        };
        let c = colour(player.role, counts[k]);
        counts[k] += 1;
        let label = format!("{} {} (slot {slot})", player.role.as_str(), counts[k]);
        if let Some(opt) = p.optimal {
            let pts = path_of(opt, slot);
            chart
                .draw_series(DashedLineSeries::new(pts, 5, 5, c.mix(0.6).stroke_width(1)))
                .map_err(err)?;
        }
        let pts = path_of(p.trajectory, slot);
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        if let (Some(&first), Some(&last)) = (pts.first(), pts.last()) {
            chart
                .draw_series(std::iter::once(Cross::new(first, 6, c.stroke_width(2))))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Circle::new(last, 4, c.filled())))
                .map_err(err)?;
            if player.role == Role::Guard {
                chart
                    .draw_series(LineSeries::new(
                        circle(last.0, last.1, s.capture_radius),
                        c.mix(0.5),
                    ))
                    .map_err(err)?;
            }
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    Ok(())
}

fn path_of(t: &Trajectory, slot: usize) -> Vec<(f64, f64)> {
    (0..t.frames())
        .map(|f| t.at(f, slot))
        .filter(|&(_, _, _, active)| active)
        .map(|(x, y, _, _)| (x, y))
        .chain(t.frames().checked_sub(1).map(|f| {
            let (x, y, _, _) = t.at(f, slot);
            (x, y)
        }))
        .collect()
}

#[cfg(test)]
mod memory_tests {
    use super::*;

    /// A figure drawn in memory is a whole PNG of the figure's size, with the curve in it (not
    /// one colour), as the file backend would write it.
    #[test]
    fn a_payoff_figure_in_memory_is_a_png_of_its_size() {
        let mean: Vec<f64> = (0..50).map(|k| 10.0 - 0.1 * k as f64).collect();
        let stderr = vec![0.5; 50];
        let bytes = payoff_curve_png(&CurvePlot {
            title: "test",
            mean: &mean,
            stderr: &stderr,
            optimal: Some(5.17),
        })
        .unwrap();
        let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), (900, 560));
        let first = img.get_pixel(0, 0);
        assert!(img.pixels().any(|p| p != first), "the figure is blank");
    }
}
