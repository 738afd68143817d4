//! Who is to blame when a wait fails, from the announced wait-for graph alone: what a
//! waiting process announces (`waiting/ROLE`, with its verdict once it decides its
//! peers are silent), the silent roots a chain of waits leads to, and how a gone peer's
//! verdict hands its root over. Pure functions of the announcements: tested without
//! processes.

use super::*;

/// The run folder's subfolder of wait announcements (`waiting/ROLE`).
pub const WAITING_DIR: &str = "waiting";

/// What a process announces in `waiting/ROLE`: the step it waits at and the roles it
/// waits for, and, once it has decided that they are silent, its verdict. A process
/// writes the verdict before it drops its node, so a peer that finds it gone (absent or
/// dead, whichever `Node::list` reads during its teardown) reads why it left.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Announcement {
    pub step: u64,
    pub awaited: Vec<Role>,
    pub verdict: Option<Verdict>,
}

/// A silence verdict: the silent roots and the waiting processes it was reached through.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verdict {
    pub roots: Vec<Role>,
    pub via: Vec<Role>,
}

impl Announcement {
    /// `STEP ROLE...` and, with a verdict, a second line `silent ROLE... via ROLE...`.
    pub fn to_text(&self) -> String {
        let mut text = format!(
            "{} {}\n",
            self.step,
            names(&self.awaited).replace(", ", " ")
        );
        if let Some(v) = &self.verdict {
            text.push_str(&format!(
                "silent {} via {}\n",
                names(&v.roots).replace(", ", " "),
                names(&v.via).replace(", ", " ")
            ));
        }
        text
    }

    /// Reads [`Announcement::to_text`]'s form; roles not in `known` are dropped, and
    /// text that is not an announcement reads as None.
    pub fn parse(text: &str, known: &[Role]) -> Option<Self> {
        let role = |name: &str| known.iter().copied().find(|r| r.node_name() == name);
        let mut lines = text.lines();
        let mut first = lines.next()?.split_whitespace();
        let step = first.next()?.parse().ok()?;
        let awaited = first.filter_map(role).collect();
        let verdict = lines.next().and_then(|line| {
            let rest = line.strip_prefix("silent")?;
            let (roots, via) = rest.split_once(" via").unwrap_or((rest, ""));
            Some(Verdict {
                roots: roots.split_whitespace().filter_map(role).collect(),
                via: via.split_whitespace().filter_map(role).collect(),
            })
        });
        Some(Self {
            step,
            awaited,
            verdict,
        })
    }
}

/// Follows the announced waits from `awaited` to the processes that are silent without
/// waiting on anyone: `(roots, via)`, `me` left out. Where every path ends in a cycle of
/// waits, everyone on it is named. `announced(r)` is r's announcement, if any.
pub fn silent_roots(
    awaited: Vec<Role>,
    me: Option<Role>,
    announced: &dyn Fn(Role) -> Option<Announcement>,
) -> (Vec<Role>, Vec<Role>) {
    let (mut roots, mut via, mut seen) = (Vec::new(), Vec::new(), Vec::new());
    let mut queue: std::collections::VecDeque<Role> = awaited.into_iter().collect();
    while let Some(r) = queue.pop_front() {
        if seen.contains(&r) || Some(r) == me {
            continue;
        }
        seen.push(r);
        match announced(r) {
            Some(a) if !a.awaited.is_empty() => {
                via.push(r);
                queue.extend(a.awaited);
            }
            _ => roots.push(r),
        }
    }
    if roots.is_empty() {
        seen.sort();
        return (seen, Vec::new());
    }
    roots.sort();
    via.sort();
    (roots, via)
}

/// What a survey that found peers gone blames, from the announcements alone: peers gone
/// with a silence verdict hand it over when every root they named (this process aside)
/// is alive; a peer gone without one is reported as it was found (died, or exited).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Blame {
    /// The verdicts of the gone peers: these roots are silent, reached through `via`.
    Silent { roots: Vec<Role>, via: Vec<Role> },
    /// These peers are gone and left no verdict that holds.
    Gone(Vec<(Role, PeerState)>),
}

/// [`Blame`] for the peers `gone` (none alive), given who is `alive` now.
pub fn blame(
    gone: &[(Role, PeerState)],
    me: Option<Role>,
    alive: &dyn Fn(Role) -> bool,
    announced: &dyn Fn(Role) -> Option<Announcement>,
) -> Blame {
    let verdicts: Vec<(Role, Option<Verdict>)> = gone
        .iter()
        .map(|&(r, _)| (r, announced(r).and_then(|a| a.verdict)))
        .collect();
    if verdicts.iter().all(|(_, v)| v.is_some()) {
        let (mut roots, mut via) = (Vec::new(), Vec::new());
        for (r, v) in &verdicts {
            let v = v.as_ref().expect("checked");
            roots.extend(v.roots.iter().copied().filter(|&x| Some(x) != me));
            via.extend(v.via.iter().copied().filter(|&x| Some(x) != me));
            via.push(*r);
        }
        roots.sort();
        roots.dedup();
        via.sort();
        via.dedup();
        via.retain(|r| !roots.contains(r));
        if !roots.is_empty() && roots.iter().all(|&r| alive(r)) {
            return Blame::Silent { roots, via };
        }
    }
    let without: Vec<(Role, PeerState)> = gone
        .iter()
        .copied()
        .filter(|&(r, _)| {
            let verdict = verdicts
                .iter()
                .find(|(g, _)| *g == r)
                .and_then(|(_, v)| v.as_ref());
            verdict.is_none()
        })
        .collect();
    // Every gone peer left a verdict, but one of its roots is no longer alive: that root
    // is gone too, and the survey names it; report them all as found.
    Blame::Gone(if without.is_empty() {
        gone.to_vec()
    } else {
        without
    })
}
