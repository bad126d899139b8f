//! Episode traces for people (`speci experts --trace`): one line per change of the running
//! primitive with the hand, each goal atom (holds or not), the goal bodies and the joints the
//! goal reads.

use super::Skill;
use crate::sim::predicates::{Pose, WorldState};
use crate::sim::robot::GRIPPER_BODY;
use crate::sim::suites::Task;

/// " touching a, b" for the bodies in contact with `body`, or nothing.
fn touching(world: &WorldState, body: &str) -> String {
    let others: Vec<&str> = world
        .contacts
        .iter()
        .filter_map(|(a, b)| {
            if a == body {
                Some(b.as_str())
            } else if b == body {
                Some(a.as_str())
            } else {
                None
            }
        })
        .collect();
    if others.is_empty() {
        String::new()
    } else {
        format!(" touching {}", others.join(", "))
    }
}

/// One line of an episode trace: the step, the running skill and primitive, the hand, each goal
/// atom (holds or not), the goal bodies' positions (in a goal region's frame where the atom names
/// one) and the joints the goal reads (`speci experts --trace`).
pub fn trace_line(task: &Task, world: &WorldState, step: usize, running: &str, ee: &Pose) -> String {
    let mut line = format!("step {step:4} {running:<40} ee [{:.3} {:.3} {:.3}]", ee.pos[0], ee.pos[1], ee.pos[2]);
    // What the hand touches: a blocked servoed palm shows here as contacts that should not be.
    line += &touching(world, GRIPPER_BODY);
    for atom in &task.goal {
        let holds = world.holds(atom).unwrap_or(false);
        line += &format!("\n    {} {atom}", if holds { "ok " } else { "not" });
        let Some(what) = atom.args.first() else { continue };
        if let Some(b) = world.bodies.get(what) {
            let p = b.pose.pos;
            // Tilt: the angle between the body's up axis and the vertical (a mug hanging from
            // its handle droops; a bowl caught on a drawer wall tips).
            let tilt = b.pose.rot[2][2].clamp(-1.0, 1.0).acos().to_degrees();
            line += &format!(" | {what} at [{:.3} {:.3} {:.3}] tilt {tilt:.1} deg", p[0], p[1], p[2]);
            line += &touching(world, what);
            if let Some(site) = atom.args.get(1).and_then(|r| world.sites.get(r)) {
                let l = site.pose.to_local(p);
                let h = site.half_size;
                line += &format!(
                    ", in region frame [{:.3} {:.3} {:.3}] of half size [{:.3} {:.3} {:.3}]",
                    l[0], l[1], l[2], h[0], h[1], h[2]
                );
            }
        }
        for site in atom.args.iter().filter_map(|a| world.sites.get(a)) {
            for j in &site.joints {
                line += &format!(" | {j} = {:.4}", world.joints.get(j).copied().unwrap_or(f64::NAN));
            }
        }
        if let Some(art) = world.articulations.get(what) {
            for j in &art.joints {
                line += &format!(" | {j} = {:.4}", world.joints.get(j).copied().unwrap_or(f64::NAN));
            }
        }
    }
    line
}

/// A skill in a few words (`PickPlace akita_black_bowl_1`).
pub(super) fn skill_label(skill: &Skill) -> String {
    match skill {
        Skill::PickPlace { object, .. } => format!("PickPlace {object}"),
        Skill::Insert { object, .. } => format!("Insert {object}"),
        Skill::PushTo { object, .. } => format!("PushTo {object}"),
        Skill::OpenDrawer { region } => format!("OpenDrawer {region}"),
        Skill::CloseDrawer { region } => format!("CloseDrawer {region}"),
        Skill::CloseDoor { body } => format!("CloseDoor {body}"),
        Skill::OpenDoor { body } => format!("OpenDoor {body}"),
        Skill::TurnKnob { body, on } => format!("TurnKnob {body} {}", if *on { "on" } else { "off" }),
    }
}
