//! The current sweep: integral LQG holding (0, 0) heading north in a current of each speed and
//! direction, with the still-water design and with the daemon's gain schedule in the same run,
//! against the design at each cell's operating point; the goal verdict per cell; and the
//! head-current (Munk moment) sweep against the yaw gain.

use std::fmt::Write as _;

use super::{HEADING_LOST_RMS_RAD, Summary, hold_demand, run_all, summarize};
use crate::config::{Config, ControlMode};
use crate::scenario::{Gains, Kind, Metrics, Scenario};

/// Current speeds of the sweep, m/s.
pub const SPEEDS_MPS: [f64; 5] = [0.0, 0.25, 0.4, 0.5, 0.6];
/// Directions the current flows toward, deg from north (the vehicle heads north, so this is
/// also the direction relative to the bow): every 30 deg.
pub const DIRS_DEG: [f64; 12] = [
    0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0, 210.0, 240.0, 270.0, 300.0, 330.0,
];

/// The goal, in cells whose hold needs less than this fraction of the most loaded thruster's
/// limit ...
pub const GOAL_DEMAND_BELOW: f64 = 0.9;
/// ... a steady offset (bias) below this, m, ...
pub const GOAL_BIAS_M: f64 = 0.005;
/// ... a heading RMS below this, rad, ...
pub const GOAL_HEADING_RMS_RAD: f64 = 0.1;
/// ... and a radial RMS at most this times the operating point's predicted RMS.
pub const GOAL_RATIO: f64 = 1.2;

/// One cell of the sweep.
#[derive(Debug, Clone)]
pub struct Cell {
    pub speed_mps: f64,
    pub toward_deg: f64,
    /// [`hold_demand`]: fraction of the most loaded thruster's limit.
    pub demand: f64,
    pub still_water: Summary,
    pub scheduled: Summary,
    /// The design at the cell's true operating point: predicted RMS position m, heading rad.
    pub predicted_m: Option<f64>,
    pub predicted_heading_rad: Option<f64>,
}

impl Cell {
    /// The scheduled design's radial RMS over the operating point's prediction.
    pub fn ratio(&self) -> Option<f64> {
        self.predicted_m.map(|p| self.scheduled.rms_radial_m.0 / p)
    }

    /// Whether the hold is asked of the goal (its thrust suffices with margin).
    pub fn within_thrust(&self) -> bool {
        self.demand < GOAL_DEMAND_BELOW
    }

    /// What of the goal the scheduled design misses (empty: met). Asked only of cells
    /// within the thrust.
    pub fn goal_misses(&self) -> Vec<String> {
        let s = &self.scheduled;
        let mut miss = Vec::new();
        if !s.all_finite {
            miss.push("not finite".to_string());
        }
        if s.bias_m >= GOAL_BIAS_M {
            miss.push(format!("bias {:.1} mm", 1e3 * s.bias_m));
        }
        if s.rms_heading_rad.0 >= GOAL_HEADING_RMS_RAD {
            miss.push(format!("heading {:.3} rad", s.rms_heading_rad.0));
        }
        match self.ratio() {
            Some(r) if r > GOAL_RATIO => miss.push(format!("ratio {r:.2}")),
            Some(_) => {}
            None => miss.push("no prediction".into()),
        }
        miss
    }

    /// "yes", "thrust-limited", or what of the goal the scheduled design misses.
    pub fn goal(&self) -> String {
        if !self.within_thrust() {
            return "thrust-limited".into();
        }
        let miss = self.goal_misses();
        if miss.is_empty() {
            "yes".into()
        } else {
            format!("**no** ({})", miss.join(", "))
        }
    }
}

fn sweep_scenario(speed_mps: f64, toward_deg: f64, gains: Gains, seed: u64) -> Scenario {
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, seed);
    s.current = (speed_mps, toward_deg);
    s.gains = gains;
    s
}

/// Runs the sweep: every speed and direction, `seeds` each, both designs.
pub fn sweep(config: &Config, seeds: u64, jobs: usize) -> anyhow::Result<Vec<Cell>> {
    let mut list = Vec::new();
    for &v in &SPEEDS_MPS {
        for &d in &DIRS_DEG {
            for gains in [Gains::StillWater, Gains::Scheduled] {
                for seed in 1..=seeds {
                    list.push(sweep_scenario(v, d, gains, seed));
                }
            }
        }
    }
    let res = run_all(config, &list, jobs)?;
    let per = seeds.max(1) as usize;
    let mut cells = Vec::new();
    for (i, chunk) in res.chunks(2 * per).enumerate() {
        let s = &list[i * 2 * per];
        let sum =
            |part: &[(Metrics, f64)]| summarize(&part.iter().map(|r| r.0).collect::<Vec<_>>());
        let (still, sched) = chunk.split_at(per.min(chunk.len()));
        let design = crate::design::for_operating_point(config, &s.true_operating_point())?;
        cells.push(Cell {
            speed_mps: s.current.0,
            toward_deg: s.current.1,
            demand: hold_demand(config, s)?,
            still_water: sum(still),
            scheduled: sum(sched),
            predicted_m: design.predicted.rms_position_m,
            predicted_heading_rad: design.predicted.rms_heading_rad,
        });
    }
    Ok(cells)
}

/// The direction at `speed_mps` where the still-water design holds worst (largest heading RMS):
/// where the mismatch sweep in the current is run.
pub fn worst_direction_deg(cells: &[Cell], speed_mps: f64) -> Option<f64> {
    cells
        .iter()
        .filter(|c| (c.speed_mps - speed_mps).abs() < 1e-9)
        .max_by(|a, b| {
            a.still_water
                .rms_heading_rad
                .0
                .total_cmp(&b.still_water.rms_heading_rad.0)
        })
        .map(|c| c.toward_deg)
}

/// Every cell: both designs side by side, the prediction at the operating point, the verdict.
pub fn table(cells: &[Cell]) -> String {
    let mut t = String::from(
        "| current, m/s | toward, ° | hold needs, % of thrust | still water: bias, mm | RMS radial, m | RMS heading, rad | scheduled: bias, mm | RMS radial, m | predicted at the point, m | measured / predicted | RMS heading, rad | goal |\n\
         |---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for c in cells {
        let (w, s) = (&c.still_water, &c.scheduled);
        let _ = writeln!(
            t,
            "| {:.2} | {:.0} | {:.0} | {:.2} | {:.4} | {:.4} | {:.2} | {:.4} | {} | {} | {:.4} | {} |",
            c.speed_mps,
            c.toward_deg,
            100.0 * c.demand,
            1e3 * w.bias_m,
            w.rms_radial_m.0,
            w.rms_heading_rad.0,
            1e3 * s.bias_m,
            s.rms_radial_m.0,
            c.predicted_m.map_or("-".into(), |p| format!("{p:.4}")),
            c.ratio().map_or("-".into(), |r| format!("{r:.3}")),
            s.rms_heading_rad.0,
            c.goal(),
        );
    }
    t
}

/// Per speed: how many directions each design holds the heading in, and the goal's count.
pub fn summary_table(cells: &[Cell]) -> String {
    let mut t = String::from(
        "| current, m/s | N per cell | heading held (RMS < 0.1 rad), still water | heading held, scheduled | worst heading RMS, still water / scheduled, rad | worst measured / predicted, scheduled, within 90 % of thrust | goal met / cells within 90 % of thrust |\n\
         |---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for &v in &SPEEDS_MPS {
        let row: Vec<&Cell> = cells
            .iter()
            .filter(|c| (c.speed_mps - v).abs() < 1e-9)
            .collect();
        let held = |f: &dyn Fn(&Cell) -> &Summary| {
            row.iter()
                .filter(|c| f(c).rms_heading_rad.0 < GOAL_HEADING_RMS_RAD)
                .count()
        };
        let worst = |f: &dyn Fn(&Cell) -> f64| row.iter().map(|c| f(c)).fold(0.0, f64::max);
        let within: Vec<&&Cell> = row.iter().filter(|c| c.within_thrust()).collect();
        let met = within.iter().filter(|c| c.goal_misses().is_empty()).count();
        let _ = writeln!(
            t,
            "| {v:.2} | {} | {} / {} | {} / {} | {:.3} / {:.3} | {:.3} | {met} / {} |",
            row.first().map_or(0, |c| c.scheduled.n),
            held(&|c| &c.still_water),
            row.len(),
            held(&|c| &c.scheduled),
            row.len(),
            worst(&|c| c.still_water.rms_heading_rad.0),
            worst(&|c| c.scheduled.rms_heading_rad.0),
            within
                .iter()
                .map(|c| c.ratio().unwrap_or(f64::NAN))
                .fold(0.0, f64::max),
            within.len(),
        );
    }
    t
}

/// Head/tail current speeds of the Munk-moment sweep, m/s (current along the body x axis).
pub const HEAD_SPEEDS: [f64; 8] = [0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6];
/// Yaw position weights (q_position of the yaw DOF) of the Munk sweep.
pub const YAW_WEIGHTS: [f64; 3] = [1.0, 4.0, 16.0];

/// One variant of the Munk sweep: its label, the yaw proportional gain of the discrete
/// still-water design (N m/rad), the truth's Munk coefficient Y_v̇ − X_u̇ (kg), and per
/// head-current speed the worse of the 0° and 180° ensembles with the [`hold_demand`] there.
pub type MunkRow = (String, f64, f64, Vec<(Summary, f64)>);

/// The heading in a current along the body x axis (0° and 180°, vehicle heading north), per
/// speed: the still-water design for the yaw weights of [`YAW_WEIGHTS`] and once with no
/// added mass in the truth (which removes the Munk moment (Y_v̇ − X_u̇) u_r v_r and nothing
/// else the loop sees but the inertia), and the gain schedule. Empty if the configuration does
/// not control x, y and yaw.
pub fn munk(config: &Config, seeds: u64, jobs: usize) -> anyhow::Result<Vec<MunkRow>> {
    use crate::config::Dof;
    let dofs = &config.controller.dofs;
    let (Some(iyaw), true) = (
        dofs.iter().position(|d| *d == Dof::Yaw),
        dofs.contains(&Dof::X) && dofs.contains(&Dof::Y),
    ) else {
        return Ok(Vec::new());
    };
    let mut variants: Vec<(String, Config, Gains)> = Vec::new();
    for &q in &YAW_WEIGHTS {
        let mut c = config.clone();
        c.controller.q_position[iyaw] *= q;
        variants.push((
            format!("still water, yaw weight × {q}"),
            c,
            Gains::StillWater,
        ));
    }
    let mut c = config.clone();
    c.sitl.truth.added_mass_scale = 0.0;
    variants.push((
        "still water, yaw weight × 1, truth without added mass (no Munk moment)".into(),
        c,
        Gains::StillWater,
    ));
    variants.push((
        "gain schedule, yaw weight × 1".into(),
        config.clone(),
        Gains::Scheduled,
    ));
    let dirs = [0.0, 180.0];
    let mut out = Vec::new();
    for (label, c, gains) in variants {
        let kp = crate::design::for_config(&c)?.discrete.k[(iyaw, iyaw)];
        let am = c.vehicle.added_mass * c.sitl.truth.added_mass_scale;
        let mut list = Vec::new();
        for &v in &HEAD_SPEEDS {
            for &d in &dirs {
                for seed in 1..=seeds {
                    list.push(sweep_scenario(v, d, gains, seed));
                }
            }
        }
        let res = run_all(&c, &list, jobs)?;
        let per = seeds.max(1) as usize;
        let mut cells = Vec::new();
        for (i, pair) in res.chunks(2 * per).enumerate() {
            let s = &list[i * 2 * per];
            let worse = pair
                .chunks(per)
                .map(|ch| summarize(&ch.iter().map(|r| r.0).collect::<Vec<_>>()))
                .max_by(|a, b| a.rms_heading_rad.0.total_cmp(&b.rms_heading_rad.0));
            if let Some(w) = worse {
                cells.push((w, hold_demand(&c, s)?));
            }
        }
        out.push((label, kp, am[1] - am[0], cells));
    }
    Ok(out)
}

pub fn munk_table(rows: &[MunkRow]) -> String {
    let mut t = String::from("| integral LQG | yaw Kp in still water, N m/rad |");
    for v in HEAD_SPEEDS {
        let _ = write!(t, " {v:.2} m/s |");
    }
    t.push_str(" heading lost from, m/s | Munk stiffness (Y_v̇ − X_u̇) U² there, N m/rad | stiffness / Kp | hold needs at 0.60 m/s, % of thrust |\n|---|---:|");
    t.push_str(&"---:|".repeat(HEAD_SPEEDS.len() + 4));
    t.push('\n');
    for (label, kp, munk, cells) in rows {
        let _ = write!(t, "| {label} | {kp:.1} |");
        for (s, _) in cells {
            let _ = write!(t, " {:.3} |", s.rms_heading_rad.0);
        }
        let lost = HEAD_SPEEDS
            .iter()
            .zip(cells)
            .find(|(_, (s, _))| s.rms_heading_rad.0 > HEADING_LOST_RMS_RAD)
            .map(|(v, _)| *v);
        let _ = match lost {
            Some(u) => write!(
                t,
                " {u:.2} | {:.0} | {:.2} |",
                munk * u * u,
                munk * u * u / kp
            ),
            None => write!(
                t,
                " not up to {:.2} | - | - |",
                HEAD_SPEEDS[HEAD_SPEEDS.len() - 1]
            ),
        };
        let _ = writeln!(
            t,
            " {:.0} |",
            100.0 * cells.last().map_or(f64::NAN, |c| c.1)
        );
    }
    t
}
