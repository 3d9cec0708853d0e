//! The mission service inside the core: the upload/download protocol, persistence, and
//! AUTO's executor picking the target.

use std::time::{Duration, Instant};

use super::commands::event_text;
use super::{Core, Outputs, Route};
use crate::config::Dof;
use crate::mission::{ExecEvent, Mission, MissionConfig, MissionInput, MissionOutput, Pose};
use crate::state::SavedMission;
use crate::types::{GcsOut, Severity};

impl Core {
    /// Restores the mission and origin saved in `--state-dir`.
    pub fn restore_mission(&mut self, saved: SavedMission) {
        // An origin set over MAVLink and saved wins over the configuration's.
        self.origin = saved.origin.or(self.origin);
        let cfg = MissionConfig {
            depth_controlled: self.dofs.contains(&Dof::Z),
            ..Default::default()
        };
        self.mission = Mission::with_items(cfg, saved.items);
        self.mission.set_origin(self.origin);
    }

    /// The mission and origin to persist, once after each change.
    pub fn take_dirty_mission(&mut self) -> Option<SavedMission> {
        std::mem::take(&mut self.mission_dirty).then(|| SavedMission {
            origin: self.origin,
            items: self.mission.items().to_vec(),
        })
    }

    /// A mission-protocol message from a ground station.
    pub fn on_mission(&mut self, now: Instant, input: MissionInput) -> Outputs {
        let t = self.t(now);
        let outs = self.mission.handle(t, input);
        let mut o = Outputs::default();
        self.gcs_heard(now, &mut o.out);
        self.mission_outputs(outs, &mut o.mission, &mut o.out);
        o
    }

    /// Sorts mission outputs: peer replies, broadcasts, persistence, notices.
    pub(super) fn mission_outputs(
        &mut self,
        outs: Vec<MissionOutput>,
        replies: &mut Vec<MissionOutput>,
        out: &mut Vec<(Route, GcsOut)>,
    ) {
        for m in outs {
            match m {
                MissionOutput::Stored(items) => {
                    tracing::info!("mission stored: {} items", items.len());
                    self.mission_dirty = true;
                    self.mission_running = false;
                }
                MissionOutput::Notice(text) => {
                    tracing::info!("mission: {text}");
                    out.push((
                        Route::All,
                        GcsOut::StatusText {
                            severity: Severity::Warning,
                            text,
                        },
                    ));
                }
                MissionOutput::SendCurrent { .. } => out.push((Route::All, GcsOut::Mission(m))),
                other => replies.push(other),
            }
        }
    }

    /// AUTO: the executor picks the target; arrivals and completion are reported, and the end
    /// of the mission (or an item that cannot be executed) switches to POSHOLD.
    pub(super) fn run_mission(&mut self, now: Instant, time_usec: u64) {
        let t = self.t(now);
        let mut events = Vec::new();
        if !self.mission_running {
            self.mission_running = true;
            events.extend(self.mission.start());
        }
        let pose_v = self.filter.pose_ned();
        let mut pose = Pose {
            position_ned_m: [0.0; 3],
            yaw_rad: 0.0,
        };
        for (i, d) in self.dofs.iter().enumerate() {
            match d {
                Dof::X => pose.position_ned_m[0] = pose_v[i],
                Dof::Y => pose.position_ned_m[1] = pose_v[i],
                Dof::Z => pose.position_ned_m[2] = pose_v[i],
                Dof::Yaw => pose.yaw_rad = pose_v[i],
                Dof::Roll | Dof::Pitch => {}
            }
        }
        // Vehicle time, so holds run in simulated time in lockstep.
        let step = self.mission.step(Duration::from_micros(time_usec), pose);
        events.extend(step.events);
        if let Some(tp) = step.target {
            let mut tgt = pose_v.clone();
            for (i, d) in self.dofs.iter().enumerate() {
                match d {
                    Dof::X => tgt[i] = tp.position_ned_m[0],
                    Dof::Y => tgt[i] = tp.position_ned_m[1],
                    Dof::Z => tgt[i] = tp.position_ned_m[2],
                    Dof::Yaw => tgt[i] = tp.yaw_rad,
                    Dof::Roll | Dof::Pitch => {}
                }
            }
            if self.target.as_ref() != Some(&tgt) {
                let _ = self.reference.set_target(&tgt);
                self.target = Some(tgt);
            }
        }
        for e in events {
            match e {
                ExecEvent::Reached { seq } => {
                    tracing::info!("mission item {seq} reached");
                    self.pending_texts.push(GcsOut::MissionReached { seq });
                }
                ExecEvent::Current { .. } => {
                    self.pending_texts
                        .push(GcsOut::Mission(self.mission.current_status()));
                }
                ExecEvent::Finished | ExecEvent::NoOrigin { .. } => {
                    let why = match e {
                        ExecEvent::NoOrigin { seq } => {
                            format!("Mission item {seq}: no global origin")
                        }
                        _ => "Mission complete".to_string(),
                    };
                    tracing::info!("{why}: POSHOLD");
                    self.pending_texts.push(GcsOut::StatusText {
                        severity: Severity::Info,
                        text: format!("{why}: POSHOLD"),
                    });
                    self.pending_texts
                        .push(GcsOut::Mission(self.mission.current_status()));
                    let d = self
                        .supervisor
                        .request_mode(t, crate::types::Mode::PosHold.custom_mode());
                    for ev in &d.events {
                        self.pending_texts.push(event_text(ev));
                    }
                    self.mission_running = false;
                }
            }
        }
    }
}
