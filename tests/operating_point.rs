//! The design at the operating point holds the heading where the still-water design loses it
//! (docs/results.md, "Heading in a head or tail current: the Munk moment"): paper sec. 4.2's
//! 0.5 m/s current, the daemon core and the simulator in one process (src/scenario.rs), one
//! design made at the true operating point and kept for the whole run, and the daemon's gain
//! schedule, which starts in still water and finds the operating point from its own estimate.

use holdfast::config::{Config, ControlMode};
use holdfast::design::{Design, for_operating_point};
use holdfast::scenario::{Gains, Kind, Metrics, Scenario, metrics, run};

fn sec42(current_toward_deg: f64, designed_there: bool) -> Scenario {
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
    s.current.1 = current_toward_deg;
    s.gains = if designed_there {
        Gains::At(s.true_operating_point())
    } else {
        Gains::StillWater
    };
    s
}

fn measure(config: &Config, s: &Scenario) -> Metrics {
    let m = metrics(&run(config, s).expect("the scenario runs"));
    assert!(m.finite, "{}: non-finite trace", s.tag());
    m
}

#[test]
fn designed_at_the_operating_point_it_holds_heading_in_head_and_tail_currents() {
    let config = Config::builtin_default().expect("the built-in configuration");
    for toward_deg in [0.0, 16.0, 180.0] {
        let s = sec42(toward_deg, true);
        let op = s.true_operating_point();
        let design: Design = for_operating_point(&config, &op).expect("design at the point");
        let predicted = design
            .predicted
            .rms_position_m
            .expect("x and y are controlled");
        let predicted_heading = design.predicted.rms_heading_rad.expect("yaw is controlled");
        let m = measure(&config, &s);
        println!(
            "current toward {toward_deg:>5.1} deg, designed there: heading RMS {:.4} rad \
             (predicted {predicted_heading:.4}), radial RMS {:.4} m (predicted {:.4} m, \
             ratio {:.2}), est RMS {:.4} m",
            m.rms_heading_rad,
            m.rms_radial_m,
            predicted,
            m.rms_radial_m / predicted,
            m.rms_estimate_m
        );
        assert!(
            m.rms_heading_rad < 0.1,
            "toward {toward_deg} deg: heading RMS {:.4} rad",
            m.rms_heading_rad
        );
        assert!(
            m.rms_radial_m < 1.2 * predicted,
            "toward {toward_deg} deg: radial RMS {:.4} m vs predicted {predicted:.4} m",
            m.rms_radial_m
        );
        // Both halves of the steady window alike: held, not a slow divergence.
        let [a, b] = m.rms_radial_halves_m;
        assert!(
            b < 1.5 * a,
            "toward {toward_deg} deg: halves {a:.4} / {b:.4} m"
        );
    }
}

#[test]
fn the_still_water_design_loses_the_heading_in_a_tail_current() {
    let config = Config::builtin_default().expect("the built-in configuration");
    let m = measure(&config, &sec42(0.0, false));
    println!(
        "current toward   0.0 deg, still-water design: heading RMS {:.4} rad, radial RMS {:.4} m",
        m.rms_heading_rad, m.rms_radial_m
    );
    assert!(
        m.rms_heading_rad > 0.1,
        "the still-water design held the heading ({:.4} rad): the check above proves nothing",
        m.rms_heading_rad
    );
}

#[test]
fn the_gain_schedule_finds_the_operating_point_and_holds_the_heading() {
    let config = Config::builtin_default().expect("the built-in configuration");
    for toward_deg in [0.0, 180.0] {
        let mut s = sec42(toward_deg, false);
        s.gains = Gains::Scheduled;
        let m = measure(&config, &s);
        println!(
            "current toward {toward_deg:>5.1} deg, scheduled: heading RMS {:.4} rad, radial RMS \
             {:.4} m, offset {:.4} m",
            m.rms_heading_rad,
            m.rms_radial_m,
            m.offset_m()
        );
        assert!(
            m.rms_heading_rad < 0.1,
            "toward {toward_deg} deg, scheduled: heading RMS {:.4} rad",
            m.rms_heading_rad
        );
        assert!(
            m.offset_m() < 0.01,
            "toward {toward_deg} deg, scheduled: steady offset {:.4} m",
            m.offset_m()
        );
    }
}
