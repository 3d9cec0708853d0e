//! The paper's Fig. 3/4 layout with `plotters`, one figure per scenario and law: row 1 the
//! pose (x, y, psi) against time with the setpoint; row 2 the generalized forces actually
//! produced with the controller's saturation limits; row 3 estimate vs measurement vs truth
//! over a 10 s window of the steady part. PNG (bitmap) and SVG.
//!
//! Text: the bitmap backend needs a font, and a fresh machine may have none, so the figures
//! use DejaVu Sans Mono compiled in from `assets/fonts/` (Bitstream Vera licence, beside it)
//! through plotters' pure-Rust `ab_glyph` renderer; no system font library is involved.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::scenario::{Row, Trace, mode_title};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSansMono.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are compiled in and known good; a failure would only drop the text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

const W: u32 = 1500;
const H: u32 = 1050;
/// Window of the estimate panels, s.
const ZOOM_S: f64 = 10.0;

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

/// Writes `<stem>.png` and `<stem>.svg`.
pub fn figure(trace: &Trace, stem: &Path) -> anyhow::Result<()> {
    register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    {
        let root = BitMapBackend::new(&png, (W, H)).into_drawing_area();
        draw(&root, trace)?;
        root.present().map_err(err)?;
    }
    {
        let root = SVGBackend::new(&svg, (W, H)).into_drawing_area();
        draw(&root, trace)?;
        root.present().map_err(err)?;
    }
    Ok(())
}

fn range(vals: impl Iterator<Item = f64>, pad_min: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(pad_min);
    let mid = 0.5 * (hi + lo);
    (mid - 0.55 * span, mid + 0.55 * span)
}

const TRUTH: RGBColor = RGBColor(0, 90, 181);
const SETPT: RGBColor = RGBColor(220, 50, 32);
const EST: RGBColor = RGBColor(0, 150, 60);
const MEAS: RGBColor = RGBColor(150, 150, 150);

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, trace: &Trace) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let s = &trace.scenario;
    let title = format!(
        "{} - {}: setpoint ({}, {}) m, {} rad; current {} m/s toward {} deg; seed {}",
        s.kind.name(),
        mode_title(s.mode),
        s.setpoint[0],
        s.setpoint[1],
        s.setpoint[2],
        s.current.0,
        s.current.1,
        s.seed
    );
    let root = root.titled(&title, ("sans-serif", 22)).map_err(err)?;
    let panels = root.split_evenly((3, 3));
    let rows = &trace.rows;
    // Decimate the long series to 10 Hz; the zoom panels keep every sample.
    let coarse: Vec<&Row> = rows.iter().step_by(5).collect();
    let t_end = rows.last().map_or(1.0, |r| r.t_s);
    let names = ["x (north), m", "y (east), m", "psi, rad"];
    for i in 0..3 {
        let (lo, hi) = range(
            coarse
                .iter()
                .flat_map(|r| [Some(r.truth[i]), r.setpoint.map(|p| p[i])])
                .flatten(),
            0.2,
        );
        let mut c = ChartBuilder::on(&panels[i])
            .caption(names[i], ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("t, s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        c.draw_series(LineSeries::new(
            coarse.iter().map(|r| (r.t_s, r.truth[i])),
            TRUTH.stroke_width(1),
        ))
        .map_err(err)?
        .label("truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], TRUTH));
        c.draw_series(LineSeries::new(
            coarse
                .iter()
                .filter_map(|r| r.setpoint.map(|p| (r.t_s, p[i]))),
            SETPT.stroke_width(2),
        ))
        .map_err(err)?
        .label("setpoint")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], SETPT));
        c.configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    let fnames = ["X, N", "Y, N", "N (yaw moment), N m"];
    for i in 0..3 {
        let lim = trace.tau_max[i];
        let (lo, hi) = range(
            coarse
                .iter()
                .map(|r| r.tau[i])
                .chain([lim, -lim].into_iter().filter(|v| v.is_finite())),
            1.0,
        );
        let mut c = ChartBuilder::on(&panels[3 + i])
            .caption(format!("{} (limit +-{lim})", fnames[i]), ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("t, s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        c.draw_series(LineSeries::new(
            coarse.iter().map(|r| (r.t_s, r.tau[i])),
            TRUTH.stroke_width(1),
        ))
        .map_err(err)?;
        if lim.is_finite() {
            for l in [lim, -lim] {
                c.draw_series(LineSeries::new(
                    [(0.0, l), (t_end, l)],
                    SETPT.stroke_width(2),
                ))
                .map_err(err)?;
            }
        }
    }
    let z0 = s.steady_from_s.min((t_end - ZOOM_S).max(0.0));
    let zoom: Vec<&Row> = rows
        .iter()
        .filter(|r| r.t_s >= z0 && r.t_s <= z0 + ZOOM_S)
        .collect();
    let znames = ["x: estimate / measurement / truth, m", "y, m", "psi, rad"];
    for i in 0..3 {
        let (lo, hi) = range(
            zoom.iter()
                .flat_map(|r| {
                    [
                        Some(r.truth[i]),
                        r.estimate.map(|p| p[i]),
                        r.measured.map(|p| p[i]),
                    ]
                })
                .flatten(),
            0.05,
        );
        let mut c = ChartBuilder::on(&panels[6 + i])
            .caption(znames[i], ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(z0..z0 + ZOOM_S, lo..hi)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("t, s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        c.draw_series(zoom.iter().filter_map(|r| {
            r.measured
                .map(|p| Circle::new((r.t_s, p[i]), 2, MEAS.filled()))
        }))
        .map_err(err)?
        .label("measurement")
        .legend(|(x, y)| Circle::new((x + 8, y), 3, MEAS.filled()));
        c.draw_series(LineSeries::new(
            zoom.iter().map(|r| (r.t_s, r.truth[i])),
            TRUTH.stroke_width(2),
        ))
        .map_err(err)?
        .label("truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], TRUTH));
        c.draw_series(LineSeries::new(
            zoom.iter()
                .filter_map(|r| r.estimate.map(|p| (r.t_s, p[i]))),
            EST.stroke_width(2),
        ))
        .map_err(err)?
        .label("estimate")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], EST));
        c.configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Colours of the current sweep's speeds, slowest first.
const SPEED_COLOURS: [RGBColor; 5] = [
    RGBColor(120, 120, 120),
    RGBColor(0, 90, 181),
    RGBColor(0, 150, 60),
    RGBColor(230, 140, 0),
    RGBColor(220, 50, 32),
];

/// The polar panels' rim is the largest value up to this current speed, m/s.
const RIM_SPEED_MPS: f64 = 0.5;

/// Writes `<stem>.png` and `<stem>.svg`: heading RMS and radial RMS against the direction the
/// current flows toward (north up, clockwise; the vehicle heads north), one closed line per
/// speed, still-water design in the top row, the gain schedule in the bottom row. Values past
/// a panel's rim (faster cells that do not hold) are drawn on the rim.
pub fn current_polar(cells: &[super::current::Cell], stem: &Path) -> anyhow::Result<()> {
    register_font();
    if let Some(d) = stem.parent() {
        std::fs::create_dir_all(d).map_err(|e| anyhow::anyhow!("{}: {e}", d.display()))?;
    }
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    {
        let root = BitMapBackend::new(&png, (1100, 1100)).into_drawing_area();
        draw_polar(&root, cells)?;
        root.present().map_err(err)?;
    }
    {
        let root = SVGBackend::new(&svg, (1100, 1100)).into_drawing_area();
        draw_polar(&root, cells)?;
        root.present().map_err(err)?;
    }
    Ok(())
}

type Pick = fn(&super::current::Cell) -> f64;

fn draw_polar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cells: &[super::current::Cell],
) -> anyhow::Result<()> {
    use super::current::SPEEDS_MPS;
    root.fill(&WHITE).map_err(err)?;
    let root = root
        .titled(
            "integral LQG in a current: RMS against the direction it flows toward (vehicle heads north)",
            ("sans-serif", 18),
        )
        .map_err(err)?;
    let panels = root.split_evenly((2, 2));
    let picks: [(&str, Pick); 4] = [
        ("still water: heading RMS, rad", |c| {
            c.still_water.rms_heading_rad.0
        }),
        ("still water: radial RMS, m", |c| {
            c.still_water.rms_radial_m.0
        }),
        ("gain schedule: heading RMS, rad", |c| {
            c.scheduled.rms_heading_rad.0
        }),
        ("gain schedule: radial RMS, m", |c| {
            c.scheduled.rms_radial_m.0
        }),
    ];
    for (panel, (name, pick)) in panels.iter().zip(picks) {
        // The rim: the largest value up to RIM_SPEED_MPS (the thrusters hold every direction
        // there); faster cells past it are drawn on the rim.
        let rim = cells
            .iter()
            .filter(|c| c.speed_mps <= RIM_SPEED_MPS + 1e-9)
            .map(pick)
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max)
            .max(1e-3)
            * 1.1;
        let mut c = ChartBuilder::on(panel)
            .caption(format!("{name} (rim {rim:.3})"), ("sans-serif", 15))
            .margin(12)
            .build_cartesian_2d(-1.15..1.15, -1.15..1.15)
            .map_err(err)?;
        for ring in [0.25, 0.5, 0.75, 1.0] {
            let pts: Vec<(f64, f64)> = (0..=72)
                .map(|k| {
                    let a = f64::from(k) * std::f64::consts::TAU / 72.0;
                    (ring * a.sin(), ring * a.cos())
                })
                .collect();
            c.draw_series(LineSeries::new(pts, MEAS.stroke_width(1)))
                .map_err(err)?;
            c.draw_series([Text::new(
                format!("{:.3}", ring * rim),
                (0.02, ring),
                ("sans-serif", 11),
            )])
            .map_err(err)?;
        }
        for k in 0..12 {
            let a = (f64::from(k) * 30.0).to_radians();
            c.draw_series(LineSeries::new(
                [(0.0, 0.0), (a.sin(), a.cos())],
                MEAS.stroke_width(1),
            ))
            .map_err(err)?;
            c.draw_series([Text::new(
                format!("{}°", k * 30),
                (1.08 * a.sin() - 0.04, 1.08 * a.cos() + 0.02),
                ("sans-serif", 11),
            )])
            .map_err(err)?;
        }
        for (v, colour) in SPEEDS_MPS.iter().zip(SPEED_COLOURS) {
            let mut pts: Vec<(f64, f64)> = cells
                .iter()
                .filter(|c| (c.speed_mps - v).abs() < 1e-9)
                .map(|cell| {
                    let r = (pick(cell) / rim).clamp(0.0, 1.0);
                    let a = cell.toward_deg.to_radians();
                    (r * a.sin(), r * a.cos())
                })
                .collect();
            if let Some(first) = pts.first().copied() {
                pts.push(first);
            }
            c.draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(err)?
                .label(format!("{v:.2} m/s"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 11))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}
