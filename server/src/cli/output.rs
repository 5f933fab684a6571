//! What the CLI writes: trajectory CSV, policy files, JSON results.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use proto::api::ControllerLabel;
use proto::{Fate, FinalPlayer};
use serde::Serialize;

use crate::game::{Game, InvaderFate, Scenario};
use crate::policies::Trajectory;

/// Writes a trajectory as tidy CSV: one row per step and slot.
pub fn write_trajectory_csv(path: &Path, scenario: &Scenario, t: &Trajectory) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    // Positions and headings at full precision: the shortest decimal that reads back as the
    // same double, so a trajectory can be compared bit for bit (the Python package's tests do).
    writeln!(w, "step,t,slot,role,x,y,heading,active")?;
    for f in 0..t.frames() {
        for (slot, p) in scenario.players().iter().enumerate() {
            let (x, y, h, a) = t.at(f, slot);
            writeln!(
                w,
                "{f},{:.4},{slot},{},{x},{y},{h},{}",
                f as f64 * t.dt,
                p.role.as_str(),
                a as u8
            )?;
        }
    }
    w.flush()?;
    Ok(())
}

/// Writes `value` as pretty JSON.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// Every player's state at the end of `game`, `labels` naming their controllers.
pub fn final_players(game: &Game, labels: &[ControllerLabel]) -> Vec<FinalPlayer> {
    game.players()
        .iter()
        .enumerate()
        .map(|(slot, p)| {
            let role = game.role(slot);
            let (fate, by) = match (role, game.fate(slot)) {
                (proto::Role::Guard, _) => (None, None),
                (_, InvaderFate::Active) => (Some(Fate::Active), None),
                (_, InvaderFate::Reached { .. }) => (Some(Fate::Reached), None),
                (_, InvaderFate::Captured { by, .. }) => (Some(Fate::Captured), Some(by)),
            };
            FinalPlayer {
                slot,
                role,
                controller: labels[slot],
                x: p.pos.x,
                y: p.pos.y,
                heading: p.heading,
                active: p.active,
                fate,
                captured_by: by,
            }
        })
        .collect()
}
