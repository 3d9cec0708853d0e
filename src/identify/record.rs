//! A recorded run (odometry in, thruster commands out, in the order they crossed the link)
//! turned into the per-DOF samples the fit takes.

use holdfast_sitl::dynamics::Model;
use holdfast_sitl::thrusters::Thrusters;
use nalgebra::Vector6;

use crate::config::Vehicle;

use super::{Dof, Sample};
use crate::types::{Odometry, ThrusterCommand};

/// One entry of a recorded vehicle link, in log order.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordItem {
    Odometry(Odometry),
    Command(ThrusterCommand),
}

/// What a log held for identification.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Record {
    pub items: Vec<RecordItem>,
    /// MANUAL_CONTROL frames (the ArduSub backend's thrust) not turned into forces: no stick map.
    pub manual_control: usize,
    /// Odometry samples made of LOCAL_POSITION_NED + ATTITUDE pairs (ArduSub's).
    pub split_odometry: usize,
    /// The log holds holdfast's own HEARTBEAT, so LOCAL_POSITION_NED + ATTITUDE from its
    /// system may be its estimate's telemetry rather than the vehicle's.
    pub holdfast_telemetry: bool,
    /// Odometry frames refused (non-finite values, unsupported frames).
    pub refused_odometry: usize,
    /// Frames that did not decode (bad CRC, unknown to the common dialect).
    pub undecodable: usize,
}

impl Record {
    pub fn odometry_count(&self) -> usize {
        self.items
            .iter()
            .filter(|i| matches!(i, RecordItem::Odometry(_)))
            .count()
    }

    pub fn command_count(&self) -> usize {
        self.items.len() - self.odometry_count()
    }
}

/// Body velocity nu = [u, v, w, p, q, r] (FRD), indexed by [`Dof::index`].
fn nu(o: &Odometry) -> Vector6<f64> {
    let (v, w) = (&o.velocity_body_mps, &o.rates_body_radps);
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The samples of one DOF: each odometry sample (its own time stamp, the vehicle's clock) with
/// the generalized force tau = T f at that time less the base model's coupling and restoring
/// terms at the measured velocities and attitude (C_RB(nu) nu + C_A(nu) nu + g: in water at
/// rest; a constant current's share is left to the fitted bias, whose known part this removes
/// so that a DOF moving while another turns is not read as damping), f the thrusters' forces by the configured
/// thruster model (holdfast-sitl's: deadband, asymmetric maximum, first-order lag) with each
/// command held from the odometry sample before it to the next (the daemon answers each sample
/// with one command). Odometry before the first command, or not later than the sample before
/// it (a restarted vehicle), is left out.
pub fn samples(record: &Record, vehicle: &Vehicle, dof: Dof) -> Vec<Sample> {
    let mut thrusters = Thrusters::new(vehicle);
    // A vehicle whose mass matrix is not positive definite fails its configuration's
    // validation before it gets here; without a model the coupling is left in the force.
    let model = Model::nominal(vehicle).ok();
    let mut commanded = false;
    let mut controls = Vec::with_capacity(8);
    let mut out: Vec<Sample> = Vec::new();
    for item in &record.items {
        match item {
            RecordItem::Command(c) => {
                let n = c.count.min(c.controls.len());
                controls.clear();
                controls.extend(c.controls[..n].iter().map(|&u| f64::from(u)));
                thrusters.set_command(&controls);
                commanded = true;
            }
            RecordItem::Odometry(o) if commanded => {
                let t_s = o.time_usec as f64 * 1e-6;
                match out.last() {
                    Some(prev) if t_s <= prev.t_s => continue,
                    Some(prev) => thrusters.advance(t_s - prev.t_s),
                    None => thrusters.advance(f64::INFINITY),
                }
                let nu = nu(o);
                let known = model.as_ref().map_or(0.0, |m| {
                    m.coupling_and_restoring(&nu, &nu, o.roll_rad, o.pitch_rad)[dof.index()]
                });
                out.push(Sample {
                    t_s,
                    velocity: nu[dof.index()],
                    force: thrusters.tau_after(0.0)[dof.index()] - known,
                });
            }
            RecordItem::Odometry(_) => {}
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn odometry(time_usec: u64, u: f64, r: f64) -> RecordItem {
        RecordItem::Odometry(Odometry {
            time_usec,
            position_ned_m: Vector3::zeros(),
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            velocity_body_mps: Vector3::new(u, 0.0, 0.0),
            rates_body_radps: Vector3::new(0.0, 0.0, r),
            position_variance_m2: None,
            yaw_variance_rad2: None,
            velocity_variance: None,
        })
    }

    fn command(controls: &[f32]) -> RecordItem {
        let mut c = [0.0f32; 8];
        c[..controls.len()].copy_from_slice(controls);
        RecordItem::Command(ThrusterCommand {
            time_usec: 0,
            controls: c,
            count: controls.len(),
        })
    }

    #[test]
    fn each_sample_gets_the_force_of_the_command_before_it() {
        let config = crate::config::Config::load(None).expect("built-in config");
        let v = &config.vehicle;
        let t = v.thrust_configuration();
        let n = v.thrusters.len();
        let full: Vec<f32> = (0..n).map(|i| if i == 0 { 1.0 } else { 0.0 }).collect();
        let half_back: Vec<f32> = (0..n).map(|i| if i == 0 { -0.5 } else { 0.0 }).collect();
        let record = Record {
            items: vec![
                odometry(1_000_000, 9.0, 9.0), // before any command: left out
                command(&full),
                odometry(1_020_000, 0.1, 0.01),
                command(&half_back),
                odometry(1_040_000, 0.2, 0.02),
                odometry(1_030_000, 0.3, 0.03), // time went back: left out
            ],
            ..Record::default()
        };
        let x = samples(&record, v, Dof::X);
        assert_eq!(x.len(), 2);
        let th = &v.thrusters[0];
        // The first sample has the command's force; the next lags toward the new one.
        let (full_n, back_n) = (th.max_forward_n, -0.5 * th.max_reverse_n);
        let decay = (-0.02 / th.time_constant_s).exp();
        assert!((x[0].force - t[(0, 0)] * full_n).abs() < 1e-9);
        let lagged = back_n + (full_n - back_n) * decay;
        assert!((x[1].force - t[(0, 0)] * lagged).abs() < 1e-9, "{x:?}");
        assert_eq!((x[0].t_s, x[0].velocity), (1.02, 0.1));
        let yaw = samples(&record, v, Dof::Yaw);
        assert!((yaw[0].force - t[(5, 0)] * full_n).abs() < 1e-9);
        assert_eq!(yaw[1].velocity, 0.02);
    }
}
