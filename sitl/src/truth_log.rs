//! Ground-truth CSV: a header row, then one row per sensor period, fixed formatting
//! (9 decimals) so the same seed gives a byte-identical file.

use std::io::{self, Write};

use crate::sim::TruthState;

/// Writes `TruthState`s as CSV. Columns: t_s,x_m,y_m,z_m,yaw_rad,u_mps,v_mps,r_radps, then
/// roll_rad,pitch_rad,w_mps,p_radps,q_radps, thrust<i>_n and cmd<i> per thruster,
/// current_n_mps,current_e_mps,current_d_mps, dist_x_n..dist_n_nm (body FRD).
#[derive(Debug)]
pub struct TruthLog<W: Write> {
    out: W,
    thrusters: usize,
    line: String,
}

impl<W: Write> TruthLog<W> {
    /// Writes the header for `thrusters` thrusters.
    pub fn new(mut out: W, thrusters: usize) -> io::Result<TruthLog<W>> {
        let mut h = String::from(
            "t_s,x_m,y_m,z_m,yaw_rad,u_mps,v_mps,r_radps,roll_rad,pitch_rad,w_mps,p_radps,q_radps",
        );
        for i in 0..thrusters {
            h.push_str(&format!(",thrust{i}_n"));
        }
        for i in 0..thrusters {
            h.push_str(&format!(",cmd{i}"));
        }
        h.push_str(",current_n_mps,current_e_mps,current_d_mps");
        h.push_str(",dist_x_n,dist_y_n,dist_z_n,dist_k_nm,dist_m_nm,dist_n_nm\n");
        out.write_all(h.as_bytes())?;
        Ok(TruthLog {
            out,
            thrusters,
            line: String::new(),
        })
    }

    /// Appends one row.
    pub fn write(&mut self, s: &TruthState) -> io::Result<()> {
        use std::fmt::Write as _;
        let l = &mut self.line;
        l.clear();
        let p = &s.position_ned_m;
        let v = &s.velocity_body_mps;
        let w = &s.rates_body_radps;
        let _ = write!(l, "{:.6}", s.t_s);
        for x in [p[0], p[1], p[2], s.yaw_rad, v[0], v[1], w[2]] {
            let _ = write!(l, ",{x:.9}");
        }
        for x in [s.roll_rad, s.pitch_rad, v[2], w[0], w[1]] {
            let _ = write!(l, ",{x:.9}");
        }
        for i in 0..self.thrusters {
            let _ = write!(l, ",{:.9}", s.thrust_n.get(i).copied().unwrap_or(0.0));
        }
        for i in 0..self.thrusters {
            let _ = write!(l, ",{:.9}", s.command.get(i).copied().unwrap_or(0.0));
        }
        for x in s.current_ned_mps.iter().chain(s.disturbance_body.iter()) {
            let _ = write!(l, ",{x:.9}");
        }
        l.push('\n');
        self.out.write_all(l.as_bytes())
    }

    /// Flushes the writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}
