//! The parameter table over MAVLink: PARAM_SET applied live (bumpless), or re-designed off
//! the control path when it changes the weights or noises ([`super::redesign`]), then
//! swapped in.

use std::collections::BTreeMap;

use super::redesign::{Redesign, op_text};
use super::{Core, Outputs, Route, healthy_allocator};
use crate::control::{Controller, ReferenceModel};
use crate::design::{Design, DesignError, OperatingPoint};
use crate::params::{Effect, ParamTable, Proposal};
use crate::types::{GcsOut, Severity};

impl Core {
    /// Parameters to persist (the values that differ from the configuration), once after
    /// each change.
    pub fn take_dirty_params(&mut self) -> Option<BTreeMap<String, f64>> {
        std::mem::take(&mut self.params_dirty).then(|| self.params.overrides())
    }

    /// The parameter table (read-only view).
    pub fn params(&self) -> &ParamTable {
        &self.params
    }

    /// PARAM_SET: every one is answered by a PARAM_VALUE with the value in force (the old
    /// one when refused, with a STATUSTEXT saying why). Weight and noise changes are
    /// re-designed off the control path first ([`Outputs::redesign`]).
    pub(super) fn param_set(&mut self, o: &mut Outputs, name: &str, value: f32) {
        let Some(index) = self.params.index_of(name) else {
            Self::text(
                o,
                Severity::Warning,
                format!("PARAM_SET: unknown parameter {name}"),
            );
            return;
        };
        let effect = self.params.spec(index).map(|s| s.effect);
        let proposal = match self.params.propose(name, value) {
            Ok(p) => p,
            Err(e) => {
                tracing::info!("PARAM_SET refused: {e}");
                Self::text(o, Severity::Warning, e.status_text());
                self.push_param(o, index);
                return;
            }
        };
        match effect {
            Some(Effect::Redesign) => {
                if self.redesign_in_flight {
                    // Latest value wins per parameter, so the queue is bounded by the
                    // table (a PARAM_SET storm cannot grow it).
                    match self.redesign_queue.iter_mut().find(|(n, _)| n == name) {
                        Some(queued) => queued.1 = value,
                        None => self.redesign_queue.push_back((name.to_string(), value)),
                    }
                } else {
                    self.redesign_in_flight = true;
                    let op = self.schedule.design_point(self.held_heading_rad());
                    o.redesign = Some(Redesign::Params { proposal, op });
                }
            }
            _ => {
                let before = self.params.clone();
                let outcome = self.params.commit(proposal);
                if let Err(reason) = self.apply_live() {
                    // Put everything back as it was: the change is refused.
                    self.params = before;
                    let _ = self.apply_live();
                    Self::text(o, Severity::Warning, format!("{name} refused: {reason}"));
                } else if outcome.changed() {
                    tracing::info!("{name} {} -> {}", outcome.old, outcome.new);
                    self.params_dirty = true;
                    if name.ends_with("_HEALTHY") {
                        self.health_text(o, name);
                    }
                    if name == "CTRL_MODE" {
                        let m = self.controller.mode();
                        Self::text(
                            o,
                            Severity::Info,
                            format!("CTRL_MODE {} ({})", m.param_value(), m.name()),
                        );
                    }
                }
                self.push_param(o, index);
            }
        }
    }

    pub(super) fn text(o: &mut Outputs, severity: Severity, text: String) {
        o.out
            .push((Route::All, GcsOut::StatusText { severity, text }));
    }

    pub(super) fn push_param(&self, o: &mut Outputs, index: u16) {
        if let Some(e) = self.params.get(index) {
            o.out.push((Route::All, param_out(&e)));
        }
    }

    /// Applies the parameter table's configuration to the running parts without a jump:
    /// the law is rebuilt with the same gains and takes over bumplessly, the reference model
    /// continues from its state, the allocator is rebuilt, gate and failsafe set.
    pub(super) fn apply_live(&mut self) -> Result<(), String> {
        let cfg = self.params.config().clone();
        let dofs = &self.dofs;
        let mut controller =
            Controller::new(&cfg.controller, self.gains.clone()).map_err(|e| e.to_string())?;
        let mut reference =
            ReferenceModel::new(&cfg.controller.reference, dofs).map_err(|e| e.to_string())?;
        let (allocator, thrusters_insufficient) =
            healthy_allocator(&cfg, dofs).map_err(|e| e.to_string())?;
        let state = self.reference.state();
        let target = self.reference.target();
        if self.reference_live {
            reference
                .reset(&state.position, &state.velocity)
                .map_err(|e| e.to_string())?;
            reference.set_target(&target).map_err(|e| e.to_string())?;
        }
        controller.adopt(&self.controller);
        controller.set_mode(cfg.controller.mode);
        self.controller = controller;
        self.reference = reference;
        self.allocator = allocator;
        self.filter
            .set_gate_sigma(cfg.estimator.innovation_gate_sigma);
        self.supervisor.set_failsafe(&cfg.failsafe);
        self.faults.thrusters_insufficient = thrusters_insufficient;
        self.config = cfg;
        Ok(())
    }

    /// The end of a re-design started by a weight change: swaps the new gains and filter in
    /// bumplessly and reports the new predicted RMS, or refuses the change (the old value
    /// stays and a STATUSTEXT says why).
    pub(super) fn finish_param_redesign(
        &mut self,
        p: Proposal,
        op: OperatingPoint,
        result: Result<Design, DesignError>,
    ) -> Outputs {
        let mut o = Outputs::default();
        let before = self.params.clone();
        let outcome = self.params.commit(p);
        let name = outcome.name.clone();
        match result {
            Ok(design) => {
                let old_rms = self.predicted_rms.0;
                match self.swap_design(&design) {
                    Ok(()) => {
                        self.schedule.adopted(op);
                        self.params_dirty |= outcome.changed();
                        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
                        let text = format!(
                            "{name} set: RMS pos {} -> {} m",
                            fmt(old_rms),
                            fmt(self.predicted_rms.0)
                        );
                        tracing::info!("{text} ({})", op_text(&op));
                        Self::text(&mut o, Severity::Info, text);
                    }
                    Err(reason) => {
                        self.params = before;
                        let _ = self.apply_live();
                        Self::text(
                            &mut o,
                            Severity::Warning,
                            format!("{name} refused: {reason}"),
                        );
                    }
                }
            }
            Err(e) => {
                self.params = before;
                tracing::warn!("{name} refused: the design failed: {e}");
                let mut text = format!("{name} refused: design failed: {e}");
                text.truncate(text.char_indices().nth(50).map_or(text.len(), |(i, _)| i));
                Self::text(&mut o, Severity::Warning, text);
            }
        }
        if let Some(index) = self.params.index_of(&name) {
            self.push_param(&mut o, index);
        }
        o
    }
}

pub(super) fn param_out(e: &crate::params::ParamEntry) -> GcsOut {
    GcsOut::ParamValue {
        name: e.name.clone(),
        value: e.value,
        index: e.index,
        count: e.count,
    }
}
