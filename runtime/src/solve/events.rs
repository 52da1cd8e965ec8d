//! Events of hybrid models: the event iteration of the specification
//! (§8.6), run by a [`Session`](crate::simulate::Session) at the start, at
//! every root of the event indicators, and after the initialization, and
//! by a Model Exchange instance at the importer's events (both are an
//! `EventHost`); and the location of a crossing on consistent values.
//!
//! In: the compiler's discrete part (`ReducedSystem::discrete`: the
//! `when`-equations and the variables they assign) lowered onto the
//! simulation's tape (`EventPlan`), and the host at the event. Out: the
//! discrete state after the event (`EventState`: `pre` values, the
//! conditions' previous values, a `terminate` and the event log) and the
//! host at consistent values (IDA restarted from them). The iteration, at
//! a fixed time:
//!
//! 1. the continuous system is solved from the states (IDA's consistent
//!    initial condition), with the relations, `pre` values and assigned
//!    variables held; what a singular system leaves undetermined (stuck
//!    friction sharing a load) is settled afresh, by least norm
//!    (`consistent::Split::Least`);
//! 2. every relation that did not cross at this event is evaluated again
//!    (and a crossed one on known values alone, once a discrete change
//!    moved its sides: `sample`'s); one that changed takes its new value
//!    and step 1 is repeated;
//! 3. the `when` branches whose condition became true (false before, true
//!    now; at the initialization only conditions that read `initial()`)
//!    assign their variables, in the compiler's order, and run their
//!    `reinit`, `assert` and `terminate`;
//! 4. if a discrete variable (one a `when` assigns, an Integer, a Boolean,
//!    a `discrete` Real) differs from its `pre` value or a branch fired,
//!    every `pre` value takes the current value and the iteration goes
//!    on; else the event is over.
//!
//! At most [`MAX_ITERATIONS`] rounds (E0508, naming the variables that
//! kept changing). Also here: where a crossing IDA's polynomial missed
//! happened (`crossing_between`, `left_threshold`), and which crossings
//! are rounding noise (`noise_crossings`). Must not: integrate, or decide
//! whether an event happens on its own (IDA's root finding, the importer
//! or the session's output times do; these only say where, within IDA's
//! last step, and whether a crossing switches anything).

use crate::ida::Ida;
use crate::report::RunError;
use crate::solve::consistent::Tolerances;
use crate::solve::simulate::{column_value, Column, Problem};
use crate::solve::tape::{truth, Tape};
use std::collections::VecDeque;
use vib_compiler::diagnostic::Span;
use vib_compiler::{ReducedSystem, VarId, WhenAction};

/// The event iteration did not settle.
pub const NOT_CONVERGED: &str = "E0508";
/// Events came ever faster (chattering, or a Zeno point).
pub const CHATTERING: &str = "E0509";

/// Rounds of the event iteration at one time before it is an error.
pub const MAX_ITERATIONS: usize = 100;

/// Chattering: this many events in a row within [`CHATTER_SPAN`]·max(1,
/// |t|) s (10 MHz switching, far beyond any mechanical time scale) stop
/// the run.
pub const CHATTER_EVENTS: usize = 100;
pub const CHATTER_SPAN: f64 = 1e-5;
/// Zeno points: this many crossings of one relation, the same way, with
/// ever shorter gaps, the last within [`ZENO_GAP`]·max(1, |t|).
pub const ZENO_EVENTS: usize = 10;
pub const ZENO_GAP: f64 = 1e-6;

/// The tape's program of the discrete part.
pub(crate) const EVENTS: usize = 3;

/// The discrete part lowered onto a simulation tape (registers of the
/// template, valid on every tape specialized from it).
#[derive(Clone, Default)]
pub(crate) struct EventPlan {
    /// The variables `when`s assign: live values on the tape.
    pub held: Vec<VarId>,
    /// Every variable with a `pre` value: the `pre(...)` the equations
    /// read, the assigned variables and the discrete unknowns.
    pub tracked: Vec<Tracked>,
    pub whens: Vec<LoweredWhen>,
    /// By relation: does it read only time, parameters, held variables and
    /// `pre` values (no continuous unknown)? Such a relation's evaluated
    /// value is exact, not the rounding of a solve (`sample`'s relations).
    pub on_knowns: Vec<bool>,
}

#[derive(Clone)]
pub(crate) struct Tracked {
    pub var: VarId,
    pub name: String,
    /// How to read its current value after the event program ran.
    pub column: Column,
    /// A change of it is a change of the discrete state (another round).
    pub discrete: bool,
    /// Integer-valued (Integer, Boolean, enumeration): read rounded, since
    /// one that the integrator solves for (in a mixed system) carries the
    /// rounding of its Newton step, which is no change.
    pub whole: bool,
}

#[derive(Clone)]
pub(crate) struct LoweredWhen {
    pub branches: Vec<LoweredBranch>,
}

#[derive(Clone)]
pub(crate) struct LoweredBranch {
    /// Registers of the conditions, whether each reads `initial()`, and
    /// its text for the event log.
    pub conditions: Vec<(u32, bool, String)>,
    /// (variable, register of its value).
    pub assign: Vec<(VarId, u32)>,
    pub actions: Vec<LoweredAction>,
}

#[derive(Clone)]
pub(crate) enum LoweredAction {
    Reinit { name: String, state: usize, sign: f64, value: u32 },
    Assert { condition: u32, message: String, warning: bool, span: Span },
    Terminate { message: String },
}

impl EventPlan {
    /// The registers of the `when` bodies (assigned values, `reinit`
    /// values, `assert` conditions), and of what else the event iteration
    /// reads (conditions, tracked columns).
    pub fn registers(&self) -> (Vec<u32>, Vec<u32>) {
        let (mut body, mut others) = (Vec::new(), Vec::new());
        for b in self.whens.iter().flat_map(|w| &w.branches) {
            others.extend(b.conditions.iter().map(|c| c.0));
            body.extend(b.assign.iter().map(|a| a.1));
            for a in &b.actions {
                match a {
                    LoweredAction::Reinit { value, .. } => body.push(*value),
                    LoweredAction::Assert { condition, .. } => body.push(*condition),
                    LoweredAction::Terminate { .. } => {}
                }
            }
        }
        others
            .extend(self.tracked.iter().filter_map(|t| if let Column::Reg(r, _) = t.column { Some(r) } else { None }));
        (body, others)
    }

    /// The expressions the event program needs (the tape template's
    /// group `EVENTS`): the `when`s' conditions and values, and the
    /// tracked variables' columns that are expressions.
    pub fn roots(sys: &ReducedSystem, columns: &[(VarId, Column)]) -> Vec<vib_compiler::ExprId> {
        let mut roots = Vec::new();
        for b in sys.discrete.whens.iter().flat_map(|w| &w.branches) {
            roots.extend(b.conditions.iter().copied());
            roots.extend(b.assign.iter().map(|(_, e)| *e));
            for a in &b.actions {
                match a {
                    WhenAction::Reinit { value, .. } => roots.push(*value),
                    WhenAction::Assert { condition, .. } => roots.push(*condition),
                    WhenAction::Terminate { .. } => {}
                }
            }
        }
        roots.extend(columns.iter().filter_map(|(_, c)| if let Column::Expr(e, _) = c { Some(*e) } else { None }));
        roots
    }

    /// Lowers the discrete part onto `template`; `tracked` are the
    /// variables with a `pre` value and their columns (expressions among
    /// them in `template`'s event group).
    /// `whole(v)` says whether `v` takes integer values only.
    pub fn lower(
        sys: &ReducedSystem,
        template: &Tape,
        tracked: Vec<(VarId, Column, bool)>,
        whole: impl Fn(VarId) -> bool,
    ) -> EventPlan {
        let name = |v: VarId| sys.names[v.0 as usize].clone();
        let tracked = tracked
            .into_iter()
            .map(|(var, column, discrete)| Tracked {
                var,
                name: name(var),
                column: match column {
                    Column::Expr(e, sign) => Column::Reg(template.slot(e), sign),
                    c => c,
                },
                discrete,
                whole: whole(var),
            })
            .collect();
        let whens = sys
            .discrete
            .whens
            .iter()
            .map(|w| LoweredWhen {
                branches: w
                    .branches
                    .iter()
                    .map(|b| LoweredBranch {
                        conditions: b
                            .conditions
                            .iter()
                            .zip(&b.at_initial)
                            .map(|(c, i)| (template.slot(*c), *i, sys.expr_text(*c)))
                            .collect(),
                        assign: b.assign.iter().map(|(v, e)| (*v, template.slot(*e))).collect(),
                        actions: b
                            .actions
                            .iter()
                            .map(|a| match a {
                                WhenAction::Reinit { var, state, sign, value, .. } => LoweredAction::Reinit {
                                    name: name(*var),
                                    state: *state,
                                    sign: *sign,
                                    value: template.slot(*value),
                                },
                                WhenAction::Assert { condition, message, warning, span } => LoweredAction::Assert {
                                    condition: template.slot(*condition),
                                    message: message.clone(),
                                    warning: *warning,
                                    span: *span,
                                },
                                WhenAction::Terminate { message, .. } => {
                                    LoweredAction::Terminate { message: message.clone() }
                                }
                            })
                            .collect(),
                    })
                    .collect(),
            })
            .collect();
        EventPlan { held: sys.discrete.held.clone(), tracked, whens, on_knowns: on_knowns(sys, template) }
    }

    pub fn is_empty(&self) -> bool {
        self.whens.is_empty() && self.tracked.is_empty()
    }

    fn n_conditions(&self) -> usize {
        self.whens.iter().flat_map(|w| &w.branches).map(|b| b.conditions.len()).sum()
    }
}

/// [`EventPlan::on_knowns`]: the relations of `template` that read no
/// state, derivative, algebraic or observed unknown.
fn on_knowns(sys: &ReducedSystem, template: &Tape) -> Vec<bool> {
    let mut unknown: rustc_hash::FxHashSet<vib_compiler::Sym> = rustc_hash::FxHashSet::default();
    unknown.extend(sys.states.iter().chain(&sys.algebraic).chain(&sys.dummy_derivatives).copied());
    unknown.extend(sys.observed.iter().map(|(s, _)| *s));
    template
        .relation_exprs()
        .iter()
        .map(|e| sys.pool.symbols(*e).iter().all(|s| s.order == 0 && !unknown.contains(s)))
        .collect()
}

/// One event, for the event log (`vibc run --events`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EventRecord {
    pub time: f64,
    /// What caused it: the relations that crossed (their text), or
    /// "initialization".
    pub causes: Vec<String>,
    /// The `when` conditions that fired (their text).
    pub fired: Vec<String>,
    /// The variables whose value changed: name, before, after.
    pub changed: Vec<(String, f64, f64)>,
    /// Rounds of the event iteration.
    pub iterations: usize,
}

/// The discrete state of a session between events.
#[derive(Clone, Default)]
pub(crate) struct EventState {
    /// Per tracked variable, its `pre` value.
    pre: Vec<f64>,
    /// Per condition (all branches, in order), its value after the last
    /// event.
    conditions: Vec<bool>,
    /// The `terminate` that ended the run: its time and message.
    pub terminated: Option<(f64, String)>,
    /// Every event so far, when logging.
    pub log: Option<Vec<EventRecord>>,
    /// Times of the latest events (chattering detection).
    recent: VecDeque<f64>,
    /// Per relation and value it took: the times of its latest crossings
    /// (Zeno detection).
    crossings: std::collections::HashMap<(usize, bool), VecDeque<f64>>,
    /// Warnings of `assert`s with `level = warning` inside `when`s.
    pub warnings: Vec<vib_compiler::Diagnostic>,
}

impl EventState {
    pub fn new(plan: &EventPlan, log: bool) -> EventState {
        EventState {
            pre: vec![0.0; plan.tracked.len()],
            conditions: vec![false; plan.n_conditions()],
            log: log.then(Vec::new),
            ..EventState::default()
        }
    }
}

/// How the continuous system is solved again at an event: to the run's
/// tolerances, and IDA's own solve aimed no further than the stop time.
#[derive(Clone, Copy)]
pub(crate) struct Restart<'a> {
    pub stop: f64,
    pub tol: Tolerances<'a>,
}

/// Why the event iteration runs.
pub(crate) enum Cause<'a> {
    /// After the initialization (`initial()` is true).
    Initialization,
    /// The start of the integration (`initial()` has become false).
    Start,
    /// A top-level input was set (a session's owner, a co-simulation
    /// master).
    Input,
    /// Root functions crossed: (relation, text) of each.
    Crossed(&'a [(usize, String)]),
}

/// The current value of every tracked variable (after the event program).
fn tracked_values(plan: &EventPlan, tape: &Tape, y: &[f64]) -> Vec<f64> {
    plan.tracked
        .iter()
        .map(|t| {
            let x = column_value(&t.column, y, tape);
            // `+ 0.0` makes a rounded -0 a 0.
            if t.whole && x.is_finite() {
                x.round() + 0.0
            } else {
                x
            }
        })
        .collect()
}

/// Sets every `pre` value to the current value.
fn take_pre(plan: &EventPlan, state: &mut EventState, tape: &mut Tape, values: &[f64]) {
    for (k, t) in plan.tracked.iter().enumerate() {
        state.pre[k] = values[k];
        tape.set_pre(t.var, values[k]);
    }
}

/// Where an event iteration runs: a point (t, y, y′) on a tape, whose
/// continuous part the host can solve again (a session's IDA, or a Model
/// Exchange instance, whose importer integrates).
pub(crate) trait EventHost {
    /// The tape and the current point.
    fn point(&mut self) -> (&mut Tape, f64, &mut [f64], &mut [f64]);
    /// Step 1: (x′, z) solved again from the states with everything
    /// discrete held; the host goes on from there.
    fn solve_again(&mut self) -> Result<(), RunError>;
    /// (x′, z) solved at another point (t, y) with everything held, into
    /// `y`, `yp`: whether that worked.
    fn solve_at(&mut self, t: f64, y: &mut [f64], yp: &mut [f64]) -> bool;
}

/// A session's IDA at an event, restarted as [`Restart`] says.
pub(crate) struct IdaHost<'a, 'b> {
    pub ida: &'a mut Ida<Problem>,
    pub solve: Restart<'b>,
}

impl EventHost for IdaHost<'_, '_> {
    fn point(&mut self) -> (&mut Tape, f64, &mut [f64], &mut [f64]) {
        let (p, t, y, yp) = self.ida.problem_at_mut();
        (&mut p.tape, t, y, yp)
    }
    fn solve_again(&mut self) -> Result<(), RunError> {
        let t = self.ida.time();
        restart(self.ida, t, self.solve)
    }
    fn solve_at(&mut self, t: f64, y: &mut [f64], yp: &mut [f64]) -> bool {
        let p = self.ida.problem();
        p.projector.project(&mut p.tape, t, y, yp, self.solve.tol).is_ok()
    }
}

/// Runs the event program at the host's current point.
fn run_events(host: &mut impl EventHost) {
    let (tape, t, y, yp) = host.point();
    tape.run_program(EVENTS, t, y, yp);
}

/// Starts the discrete state before the initial event, after
/// [`left_limits`] took the `pre` values from the initial point: no
/// condition was true before, except the ones true at the start that do
/// not read `initial()`.
pub(crate) fn start(plan: &EventPlan, state: &mut EventState, host: &mut impl EventHost) {
    run_events(host);
    let (tape, _, _, _) = host.point();
    let mut k = 0;
    for b in plan.whens.iter().flat_map(|w| &w.branches) {
        for (reg, at_initial, _) in &b.conditions {
            // A condition true at the start is not an edge, unless it reads
            // `initial()` (specification §8.6).
            state.conditions[k] = !at_initial && truth(tape.reg(*reg));
            k += 1;
        }
    }
}

/// The events of the start: the initialization's (with `initial()` true,
/// where the conditions that read it fire), then the start of the
/// integration's ([`begin_integration`]).
pub(crate) fn initialize(plan: &EventPlan, state: &mut EventState, host: &mut impl EventHost) -> Result<(), RunError> {
    initialization(plan, state, host)?;
    begin_integration(plan, state, host)
}

/// The initialization's event iteration, with `initial()` true.
pub(crate) fn initialization(
    plan: &EventPlan,
    state: &mut EventState,
    host: &mut impl EventHost,
) -> Result<(), RunError> {
    host.point().0.set_initial(true);
    let before = left_limits(plan, state, host);
    start(plan, state, host);
    iterate(plan, state, host, Cause::Initialization, before)
}

/// The event at the start of the integration, `initial()` false again
/// (a `sample` ticking at the start fires here).
pub(crate) fn begin_integration(
    plan: &EventPlan,
    state: &mut EventState,
    host: &mut impl EventHost,
) -> Result<(), RunError> {
    host.point().0.set_initial(false);
    let before = left_limits(plan, state, host);
    iterate(plan, state, host, Cause::Start, before)
}

/// The left limits at an event, before anything switches: every `pre`
/// value takes the value just before (returned, for the event log).
pub(crate) fn left_limits(plan: &EventPlan, state: &mut EventState, host: &mut impl EventHost) -> Vec<f64> {
    run_events(host);
    let (tape, _, y, _) = host.point();
    let values = tracked_values(plan, tape, y);
    take_pre(plan, state, tape, &values);
    values
}

/// The event iteration at IDA's current time (see the module's
/// documentation), after [`left_limits`] gave `before` and the crossed
/// relations switched.
pub(crate) fn iterate(
    plan: &EventPlan,
    state: &mut EventState,
    host: &mut impl EventHost,
    cause: Cause<'_>,
    before: Vec<f64>,
) -> Result<(), RunError> {
    let t = host.point().1;
    let crossed: Vec<usize> = match &cause {
        Cause::Crossed(c) => c.iter().map(|(r, _)| *r).collect(),
        Cause::Initialization | Cause::Start | Cause::Input => Vec::new(),
    };
    let mut fired_text: Vec<String> = Vec::new();
    let mut changing: Vec<String> = Vec::new();
    let mut seen: Vec<Vec<bool>> = Vec::new();
    // The relations this event's iteration switched.
    let mut switched: Vec<usize> = Vec::new();
    // Each crossed relation's lhs − rhs at the crossing (the first round).
    let mut at_crossing: Vec<(usize, f64)> = Vec::new();
    let mut rounds = 0;
    loop {
        rounds += 1;
        if rounds > MAX_ITERATIONS {
            return Err(RunError::new(
                NOT_CONVERGED,
                t,
                format!("the event iteration at t = {t} did not settle after {MAX_ITERATIONS} rounds"),
            )
            .note(format!("still changing: {}", changing.join(", ")))
            .note(match &cause {
                Cause::Initialization => "the event: the initialization".to_string(),
                Cause::Start => "the event: the start of the integration".to_string(),
                Cause::Input => "the event: an input was set".to_string(),
                Cause::Crossed(c) => {
                    format!("the event: {}", c.iter().map(|(_, t)| t.as_str()).collect::<Vec<_>>().join("; "))
                }
            })
            .hint("the discrete equations switch each other back and forth: check the conditions that set these variables"));
        }
        host.solve_again()?;
        // Only a crossed relation on known values can be evaluated again.
        if at_crossing.is_empty() && crossed.iter().any(|r| plan.on_knowns.get(*r).copied().unwrap_or(false)) {
            let (tape, t, y, yp) = host.point();
            tape.held = false;
            tape.run(t, y, yp);
            tape.held = true;
            at_crossing = crossed.iter().map(|&r| (r, gap(tape.relation_sides(r)))).collect();
        }
        let still_crossed =
            if at_crossing.is_empty() { crossed.clone() } else { still_at_crossing(plan, host, &at_crossing) };
        if relations_changed(host, &still_crossed, !matches!(cause, Cause::Initialization), &mut seen, &mut switched) {
            continue;
        }
        run_events(host);
        let (tape, _, y, _) = host.point();
        let now = tracked_values(plan, tape, y);
        changing = plan
            .tracked
            .iter()
            .zip(now.iter().zip(&state.pre))
            .filter(|(tr, (a, b))| tr.discrete && !same(**a, **b))
            .map(|(tr, (a, b))| format!("{} ({} → {})", tr.name, b, a))
            .collect();
        let fired = fire(plan, state, host, matches!(cause, Cause::Initialization), &mut fired_text)?;
        if changing.is_empty() && !fired {
            break;
        }
        let (tape, _, _, _) = host.point();
        take_pre(plan, state, tape, &now);
        // New `pre` values: a new system, whose relation values are all
        // open again.
        seen.clear();
    }
    let quiet = matches!(cause, Cause::Initialization | Cause::Start) && fired_text.is_empty() && rounds == 1;
    if let Some(log) = state.log.as_mut().filter(|_| !quiet) {
        run_events(host);
        let (tape, _, y, _) = host.point();
        let after = tracked_values(plan, tape, y);
        let changed = plan
            .tracked
            .iter()
            .zip(before.iter().zip(&after))
            .filter(|(_, (a, b))| !same(**a, **b))
            .map(|(tr, (a, b))| (tr.name.clone(), *a, *b))
            .collect();
        let causes = match &cause {
            Cause::Initialization => vec!["initialization".to_string()],
            Cause::Start => vec!["start".to_string()],
            Cause::Input => vec!["input".to_string()],
            Cause::Crossed(c) => c.iter().map(|(_, text)| text.clone()).collect(),
        };
        log.push(EventRecord { time: t, causes, fired: fired_text, changed, iterations: rounds });
    }
    Ok(())
}

/// IDA locates a crossing on its interpolating polynomial, where an
/// algebraic unknown outside the error test can be far from the solution:
/// the torque of a stuck friction element while the states stand still and
/// the steps grow long (a bearing broke away 0.03 s late). The crossing is
/// located again on consistent values (the states interpolated, the rest
/// solved from them) within IDA's last step, no earlier than `from` (the
/// last point already returned), by the Illinois method, and IDA moves
/// there. Returns the event's time and the roots that cross at it; IDA's
/// own when the values cannot be solved.
pub(crate) fn relocate_crossing(
    ida: &mut Ida<Problem>,
    from: f64,
    t: f64,
    info: &[i32],
    tol: Tolerances<'_>,
) -> (f64, Vec<i32>) {
    let (lo, hi) = ida.last_step();
    relocate_within(ida, lo.max(from), hi, t, info, tol)
}

/// The crossed roots of `info` whose relation is within rounding of its
/// threshold at the host's point and still is a little later (along y′,
/// the rest solved there): rounding noise around the threshold, as IDA's
/// values of the speed of a stuck element cross zero back and forth. A
/// true crossing moves away from its threshold.
pub(crate) fn noise_crossings(host: &mut impl EventHost, info: &[i32]) -> Vec<usize> {
    let crossed: Vec<usize> = (0..info.len()).filter(|k| info[*k] != 0).collect();
    if crossed.is_empty() {
        return crossed;
    }
    let (tape, t, y, yp) = host.point();
    tape.held = false;
    tape.run_relations(t, y, yp);
    tape.held = true;
    let near = tape.relations_at_threshold();
    let now: Vec<usize> = crossed.into_iter().filter(|k| near[tape.relation_of_root(*k)].is_some()).collect();
    if now.is_empty() {
        return now;
    }
    let dt = 1e-6 * t.abs().max(1.0);
    let (here, here_p) = (y.to_vec(), yp.to_vec());
    let mut ahead: Vec<f64> = here.iter().zip(&here_p).map(|(a, b)| a + dt * b).collect();
    let mut ahead_p = here_p.clone();
    if !host.solve_at(t + dt, &mut ahead, &mut ahead_p) {
        return Vec::new();
    }
    let (tape, _, _, _) = host.point();
    tape.held = false;
    tape.run_relations(t + dt, &ahead, &ahead_p);
    let later = tape.relations_at_threshold();
    tape.run_relations(t, &here, &here_p);
    tape.held = true;
    now.into_iter().filter(|k| later[tape.relation_of_root(*k)].is_some()).collect()
}

/// The root functions at IDA's current point, which is consistent (an
/// output time solved, or the restart after an event): what
/// [`crossing_between`] takes as the values at the start of the next
/// interval, where IDA may no longer interpolate.
pub(crate) fn roots_here(ida: &mut Ida<Problem>) -> Vec<f64> {
    let (p, t, y, yp) = ida.problem_at_mut();
    let mut g = vec![0.0; p.tape.n_relations()];
    crate::solve::ida::DaeProblem::roots(p, t, &*y, &*yp, &mut g);
    g
}

/// What [`crossing_between`] found: the event (its time and roots, IDA
/// moved there), and else the root functions at the output time.
pub(crate) enum Between {
    Event(f64, Vec<i32>),
    Quiet(Option<Vec<f64>>),
}

/// A crossing between `from` and the output time `t` that IDA's polynomial
/// put after `t`: a root function whose consistent values at the two ends
/// differ in sign (when IDA still interpolates at `from`). The event's
/// time (located as in [`relocate_crossing`]) and its roots, IDA moved
/// there. A root function exactly zero at `from` (its values there given
/// as `at_from` when the last event or output left them: IDA interpolates
/// only within its last step) that leaves zero to the side its relation is
/// not held on is an event too ([`left_threshold`]).
pub(crate) fn crossing_between(
    ida: &mut Ida<Problem>,
    from: f64,
    at_from: Option<Vec<f64>>,
    was_muted: &[usize],
    t: f64,
    tol: Tolerances<'_>,
) -> Between {
    if ida.problem_ref().tape.n_relations() == 0 || from >= t || from.is_nan() {
        return Between::Quiet(None);
    }
    let n = ida.y().len();
    let (mut y, mut yp) = (vec![0.0; n], vec![0.0; n]);
    let interpolated = consistent_roots(ida, from, &mut y, &mut yp, tol);
    let Some(g_t) = consistent_roots(ida, t, &mut y, &mut yp, tol) else { return Between::Quiet(None) };
    let tape = &ida.problem_ref().tape;
    let switches = |k: usize, dir: i32| tape.crossing_value(k, dir > 0) != tape.held_value(k);
    // A root function exactly zero at `from` (as the last event left it)
    // that left zero to the side its relation is not held on.
    let g_from = at_from.as_ref().or(interpolated.as_ref());
    let mut left: Vec<i32> = match g_from {
        Some(g_from) => g_from
            .iter()
            .zip(&g_t)
            .enumerate()
            .map(|(k, (a, b))| {
                let dir = b.signum() as i32;
                if *a == 0.0 && *b != 0.0 && switches(k, dir) {
                    dir
                } else {
                    0
                }
            })
            .collect(),
        None => vec![0; g_t.len()],
    };
    // And so is one muted since its last crossing, of rounding noise
    // (`noise_crossings`), that is now clear of its threshold on that side.
    if !was_muted.is_empty() {
        let near = tape.relations_at_threshold();
        for &k in was_muted {
            let dir = g_t[k].signum() as i32;
            if g_t[k] != 0.0 && switches(k, dir) && near[tape.relation_of_root(k)].is_none() {
                left[k] = dir;
            }
        }
    }
    // A crossing, seen where IDA still interpolates at `from`. Only one
    // that switches its relation (not one back to the side it is held on,
    // a rounding error after the last event).
    let info: Vec<i32> = match &interpolated {
        Some(g_from) => g_from
            .iter()
            .zip(&g_t)
            .enumerate()
            .map(|(k, (a, b))| {
                let dir = if *b > *a { 1 } else { -1 };
                let crosses = *a != 0.0 && *b != 0.0 && (*a > 0.0) != (*b > 0.0);
                if crosses && switches(k, dir) {
                    dir
                } else {
                    0
                }
            })
            .collect(),
        None => Vec::new(),
    };
    if info.iter().all(|d| *d == 0) {
        if left.iter().any(|d| *d != 0) {
            let lo = from.max(ida.last_step().0);
            if let Some((at, left)) = left_threshold(ida, lo, t, left, tol) {
                return Between::Event(at, left);
            }
        }
        // Back to IDA's own point at `t` (the output's values are solved
        // from it again by the caller).
        return Between::Quiet(Some(g_t));
    }
    let g_from = interpolated.expect("a crossing was seen on it");
    let (at, info) = locate(ida, [from, t], t, &info, tol, [&g_from, &g_t, &g_t]);
    if at == t {
        let (_, _, y0, yp0) = ida.problem_at_mut();
        y0.copy_from_slice(&y);
        yp0.copy_from_slice(&yp);
    }
    Between::Event(at, info)
}

/// The relations of `info`, exactly at their thresholds at the last event
/// (which left them there: a gear or a clutch at its breakaway, where the
/// acceleration is zero at that instant and the speed grows with the
/// square of the time after), are clear of them at `t` on the side they
/// are not held on. IDA reports no root for a function that leaves zero,
/// so the event is found here: at the earliest time, by bisection, where
/// every one of them is clear (beyond rounding, as
/// [`Tape::relations_at_threshold`] judges) on its new side, no earlier
/// than `from` (the start of IDA's last step, if the event was before);
/// IDA is moved there.
fn left_threshold(
    ida: &mut Ida<Problem>,
    from: f64,
    t: f64,
    info: Vec<i32>,
    tol: Tolerances<'_>,
) -> Option<(f64, Vec<i32>)> {
    let n = ida.y().len();
    let (mut y, mut yp) = (vec![0.0; n], vec![0.0; n]);
    let clear_at = |ida: &mut Ida<Problem>, c: f64, y: &mut [f64], yp: &mut [f64]| -> Option<bool> {
        let g = consistent_roots(ida, c, y, yp, tol)?;
        let tape = &ida.problem_ref().tape;
        let near = tape.relations_at_threshold();
        Some(
            info.iter()
                .enumerate()
                .filter(|(_, d)| **d != 0)
                .all(|(k, d)| (g[k] > 0.0) == (*d > 0) && g[k] != 0.0 && near[tape.relation_of_root(k)].is_none()),
        )
    };
    if !clear_at(ida, t, &mut y, &mut yp)? {
        return None;
    }
    let resolution = 100.0 * f64::EPSILON * (t.abs() + (t - from));
    let (mut lo, mut hi) = (from, t);
    while hi - lo > resolution {
        let c = 0.5 * (lo + hi);
        if clear_at(ida, c, &mut y, &mut yp)? {
            hi = c;
        } else {
            lo = c;
        }
    }
    consistent_roots(ida, hi, &mut y, &mut yp, tol)?;
    ida.move_to(hi, &y, &yp);
    Some((hi, info))
}

/// [`relocate_crossing`] within [lo, hi], IDA's root at `t`.
fn relocate_within(
    ida: &mut Ida<Problem>,
    lo: f64,
    hi: f64,
    t: f64,
    info: &[i32],
    tol: Tolerances<'_>,
) -> (f64, Vec<i32>) {
    let unchanged = (t, info.to_vec());
    if !(lo < t && t <= hi) {
        return unchanged;
    }
    let n = ida.y().len();
    let (mut y, mut yp) = (vec![0.0; n], vec![0.0; n]);
    let Some(g_lo) = consistent_roots(ida, lo, &mut y, &mut yp, tol) else { return unchanged };
    let Some(g_hi) = consistent_roots(ida, hi, &mut y, &mut yp, tol) else { return unchanged };
    let Some(g_t) = consistent_roots(ida, t, &mut y, &mut yp, tol) else { return unchanged };
    locate(ida, [lo, hi], t, info, tol, [&g_lo, &g_hi, &g_t])
}

/// The Illinois search of [`relocate_within`], given the root functions'
/// consistent values at `lo`, `hi` and `t`.
fn locate(
    ida: &mut Ida<Problem>,
    [lo, hi]: [f64; 2],
    t: f64,
    info: &[i32],
    tol: Tolerances<'_>,
    [g_lo, g_hi, g_t]: [&[f64]; 3],
) -> (f64, Vec<i32>) {
    let unchanged = (t, info.to_vec());
    let n = ida.y().len();
    let (mut y, mut yp) = (vec![0.0; n], vec![0.0; n]);
    let resolution = 100.0 * f64::EPSILON * (hi.abs() + (hi - lo));
    let mut times = vec![f64::INFINITY; info.len()];
    for k in (0..info.len()).filter(|k| info[*k] != 0) {
        let old = g_lo[k] > 0.0;
        if g_lo[k] == 0.0 || (g_hi[k] > 0.0) == old || g_t[k] == 0.0 {
            times[k] = t;
            continue;
        }
        // [a, b] brackets the crossing: g(a) on the old side, g(b) not.
        let (mut a, mut b, mut ga, mut gb) =
            if (g_t[k] > 0.0) == old { (t, hi, g_t[k], g_hi[k]) } else { (lo, t, g_lo[k], g_t[k]) };
        let mut side = 0;
        for _ in 0..100 {
            if b - a <= resolution {
                break;
            }
            let c = (a * gb - b * ga) / (gb - ga);
            let c = if c > a && c < b { c } else { 0.5 * (a + b) };
            let Some(g) = consistent_roots(ida, c, &mut y, &mut yp, tol) else { return unchanged };
            let gc = g[k];
            if gc == 0.0 || (gc > 0.0) != old {
                (b, gb) = (c, gc);
                // Illinois: halve the value kept twice at the other end.
                if side == 1 {
                    ga *= 0.5;
                }
                side = 1;
            } else {
                (a, ga) = (c, gc);
                if side == -1 {
                    gb *= 0.5;
                }
                side = -1;
            }
        }
        times[k] = b;
    }
    let first = times.iter().copied().fold(f64::INFINITY, f64::min);
    if !first.is_finite() || first == t {
        return unchanged;
    }
    if consistent_roots(ida, first, &mut y, &mut yp, tol).is_none() {
        return unchanged;
    }
    ida.move_to(first, &y, &yp);
    let info = info.iter().zip(&times).map(|(d, tk)| if *tk <= first + resolution { *d } else { 0 }).collect();
    (first, info)
}

/// The root functions at `t` on consistent values: the states as IDA
/// interpolates them, (x′, z) solved from them with the relations held;
/// `y`, `yp` hold that point.
fn consistent_roots(
    ida: &mut Ida<Problem>,
    t: f64,
    y: &mut [f64],
    yp: &mut [f64],
    tol: Tolerances<'_>,
) -> Option<Vec<f64>> {
    if !ida.interpolate(t, y, yp) {
        return None;
    }
    let p = ida.problem();
    p.projector.project(&mut p.tape, t, y, yp, tol).ok()?;
    let mut g = vec![0.0; p.tape.n_relations()];
    crate::solve::ida::DaeProblem::roots(p, t, y, yp, &mut g);
    Some(g)
}

/// How the event log names the crossing of root `k`: its relation, and
/// that relation's text with the value it took (`h < 0 → true`).
pub(crate) fn crossing_text(tape: &Tape, texts: &[String], k: usize) -> (usize, String) {
    let r = tape.relation_of_root(k);
    (r, format!("{} → {}", texts.get(r).map(String::as_str).unwrap_or(""), tape.modes[r]))
}

/// Equal, NaN included (a NaN that stays NaN is no change).
fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

/// Step 1: (x′, z) solved from the states by Newton's method on
/// ∂F/∂(x′, z) (`consistent.rs`: one step for a system that the event
/// made another linear one), and IDA restarted from there; where that
/// fails, IDA's own consistent-initial-condition solve.
fn restart(ida: &mut Ida<Problem>, t: f64, solve: Restart<'_>) -> Result<(), RunError> {
    let (p, t_now, y, yp) = ida.problem_at_mut();
    if p.projector.project_afresh(&mut p.tape, t_now, y, yp, solve.tol).is_ok() {
        return ida.reinit().map_err(RunError::from);
    }
    let tout1 = t + (1e-6 * (1.0 + t.abs())).min((solve.stop - t).max(1e-12));
    ida.restart(tout1).map_err(RunError::from)
}

/// Evaluates every relation at IDA's point; those that did not cross at
/// this event and now have another value than held take it. Whether any
/// did. With `look_ahead` (not during the initialization, where a
/// relation has its value at the start), one exactly at its threshold
/// takes the value it has just after.
///
/// Switching every changed relation at once can cycle in a mixed system
/// (MSL's friction at the end of a slip: under "slide forward" the
/// solution says "backward", under "backward" it says "forward", and only
/// "stuck", with neither, is consistent). `seen` holds the relation
/// values tried at this event; when switching all would return to one of
/// them, a single relation switches instead (the first whose switch gives
/// values not tried yet).
fn relations_changed(
    host: &mut impl EventHost,
    crossed: &[usize],
    look_ahead: bool,
    seen: &mut Vec<Vec<bool>>,
    switched: &mut Vec<usize>,
) -> bool {
    let (tape, t, y, yp) = host.point();
    tape.held = false;
    tape.run(t, y, yp);
    tape.held = true;
    let mut values = tape.relation_values();
    // A relation at its threshold (`v < 0` with v = 0 at the start) or
    // within rounding of it (`w_rel > 0` of a clutch that is stuck) takes
    // the value it has just after, judged a little ahead along y′ (IDA
    // reports no root for a function that leaves zero); if it stays there,
    // one within rounding keeps the value it holds (rounding does not
    // switch a relation), and so does an exact one that this event's
    // iteration switched — its switch put it on its threshold, which is
    // consistent with either value (a friction element that breaks away
    // at its limit while another still holds the load: its path parameter
    // then sits exactly at the limit, with zero acceleration; switching it
    // back would cycle). Any other exact one keeps its exact value.
    let at_threshold = tape.relations_at_threshold();
    let near: Vec<usize> =
        (0..at_threshold.len()).filter(|r| at_threshold[*r].is_some() && !crossed.contains(r)).collect();
    for &r in &near {
        if at_threshold[r] == Some(false) {
            values[r] = tape.modes[r];
        }
    }
    if look_ahead && !near.is_empty() {
        // The states a little ahead along y′, and the rest (x′, z) solved
        // there with the relations held: a relation on a derivative (the
        // relative speed der(φ₂) − der(φ₁) of a clutch whose angles are
        // the states) moves too, as y′ alone would not.
        let dt = 1e-6 * t.abs().max(1.0);
        let mut ahead: Vec<f64> = y.iter().zip(yp.iter()).map(|(a, b)| a + dt * b).collect();
        let (here, here_p) = (y.to_vec(), yp.to_vec());
        let mut yp_ahead = here_p.clone();
        if !host.solve_at(t + dt, &mut ahead, &mut yp_ahead) {
            yp_ahead.copy_from_slice(&here_p);
        }
        let (tape, _, _, _) = host.point();
        tape.held = false;
        tape.run_relations(t + dt, &ahead, &yp_ahead);
        tape.held = true;
        let later = tape.relation_values();
        let still = tape.relations_at_threshold();
        for &r in &near {
            if still[r].is_none() {
                values[r] = later[r];
            } else if switched.contains(&r) {
                values[r] = tape.modes[r];
            }
        }
        tape.held = false;
        tape.run(t, &here, &here_p);
        tape.held = true;
    }
    let (tape, _, _, _) = host.point();
    let differing: Vec<usize> =
        (0..values.len()).filter(|r| !crossed.contains(r) && tape.modes[*r] != values[*r]).collect();
    if differing.is_empty() {
        return false;
    }
    if seen.is_empty() {
        seen.push(tape.modes.clone());
    }
    let mut all = tape.modes.clone();
    for &r in &differing {
        all[r] = values[r];
    }
    let next = if !seen.contains(&all) {
        all
    } else {
        let single = differing.iter().map(|&r| {
            let mut m = tape.modes.clone();
            m[r] = values[r];
            m
        });
        let mut single = single.filter(|m| !seen.contains(m));
        single.next().unwrap_or(all)
    };
    for (r, v) in next.iter().enumerate() {
        if tape.modes[r] != *v {
            tape.hold_relation(r, *v);
            if !switched.contains(&r) {
                switched.push(r);
            }
        }
    }
    seen.push(next);
    true
}

fn gap((l, r): (f64, f64)) -> f64 {
    l - r
}

/// The crossed relations that still hold the value their crossing gave
/// them. A crossed relation sits at its threshold, where its evaluated
/// value is rounding; but one on known values alone
/// ([`EventPlan::on_knowns`]) whose sides a discrete change at the event
/// moved away (the relation `time >= start + interval*pre(k)` of a
/// `sample` once its tick counter `k` steps) has its evaluated value, as
/// any other relation. (One on unknowns keeps its crossing's value: a
/// friction element's path parameter moves with its mode, and its
/// relations must not switch back with it.)
fn still_at_crossing(plan: &EventPlan, host: &mut impl EventHost, at_crossing: &[(usize, f64)]) -> Vec<usize> {
    let (tape, t, y, yp) = host.point();
    tape.held = false;
    tape.run(t, y, yp);
    tape.held = true;
    let moved = |r: usize, before: f64| {
        let (l, rhs) = tape.relation_sides(r);
        let scale = 1e-9 * l.abs().max(rhs.abs()).max(1.0);
        let now = gap((l, rhs));
        (now - before).abs() > scale && now.abs() > scale
    };
    at_crossing
        .iter()
        .filter(|(r, before)| !plan.on_knowns.get(*r).copied().unwrap_or(false) || !moved(*r, *before))
        .map(|(r, _)| *r)
        .collect()
}

/// Step 3: the branches whose condition became true run. Whether any did.
fn fire(
    plan: &EventPlan,
    state: &mut EventState,
    host: &mut impl EventHost,
    initial: bool,
    fired_text: &mut Vec<String>,
) -> Result<bool, RunError> {
    // The conditions now, and which branch of each `when` fires (the first
    // whose condition became true).
    let (tape, t, _, _) = host.point();
    let mut active = Vec::new();
    let mut k = 0;
    for (w, when) in plan.whens.iter().enumerate() {
        let mut chosen = None;
        for (b, branch) in when.branches.iter().enumerate() {
            for (reg, at_initial, text) in &branch.conditions {
                let now = truth(tape.reg(*reg));
                let edge = now && !state.conditions[k] && (!initial || *at_initial);
                if edge && chosen.is_none() {
                    chosen = Some(b);
                    fired_text.push(text.clone());
                }
                state.conditions[k] = now;
                k += 1;
            }
        }
        if let Some(b) = chosen {
            active.push((w, b));
        }
    }
    if active.is_empty() {
        return Ok(false);
    }
    // Assignments in the compiler's order, each seeing those before it.
    let rank = |v: VarId| plan.held.iter().position(|h| *h == v).unwrap_or(usize::MAX);
    let mut assign: Vec<(VarId, u32)> =
        active.iter().flat_map(|(w, b)| plan.whens[*w].branches[*b].assign.iter().copied()).collect();
    assign.sort_by_key(|(v, _)| rank(*v));
    for (v, reg) in assign {
        run_events(host);
        let (tape, t, y, yp) = host.point();
        let x = tape.eval_when_value(reg, t, y, yp);
        tape.set_input(v, x);
    }
    run_events(host);
    let mut reinits = Vec::new();
    let (tape, _, y, yp) = host.point();
    for (w, b) in &active {
        for a in &plan.whens[*w].branches[*b].actions {
            match a {
                LoweredAction::Reinit { state: k, sign, value, name } => {
                    let x = tape.eval_when_value(*value, t, y, yp);
                    if !x.is_finite() {
                        return Err(RunError::new(
                            crate::report::NOT_FINITE,
                            t,
                            format!("`reinit({name}, …)` at t = {t} gives {x}"),
                        ));
                    }
                    reinits.push((*k, sign * x));
                }
                LoweredAction::Assert { condition, message, warning, span } => {
                    if tape.eval_when_value(*condition, t, y, yp) == 0.0 {
                        let d = vib_compiler::Diagnostic::warning(
                            crate::solve::watch::ASSERT_WARNING,
                            format!("assertion failed at t = {t}: {message}"),
                        )
                        .at(*span, "this condition was false at an event");
                        if !*warning {
                            return Err(RunError::new(
                                crate::solve::watch::ASSERT_FAILED,
                                t,
                                format!("assertion failed at t = {t}: {message}"),
                            )
                            .at(Some(*span), "this condition was false at an event"));
                        }
                        state.warnings.push(d);
                    }
                }
                LoweredAction::Terminate { message } => {
                    state.terminated.get_or_insert((t, message.clone()));
                }
            }
        }
    }
    let (_, _, y, _) = host.point();
    for (k, x) in reinits {
        y[k] = x;
    }
    Ok(true)
}

/// Chattering and Zeno behaviour, checked at every event at `t`
/// (`crossed`: the relations that crossed, and the value each took):
///
/// - *chattering*: the latest [`CHATTER_EVENTS`] events came within
///   [`CHATTER_SPAN`]·max(1, |t|) s;
/// - *a Zeno point*: one relation crossed the same way [`ZENO_EVENTS`]
///   times in a row with ever shorter gaps between them, the last shorter
///   than [`ZENO_GAP`]·max(1, |t|): the events accumulate at a time the
///   integrator cannot pass (a ball bouncing ever lower), and going on
///   would miss crossings silently.
///
/// Either is error E0509, with the results up to `t` kept.
pub(crate) fn check_chattering(
    state: &mut EventState,
    t: f64,
    crossed: &[(usize, String, bool)],
) -> Result<(), RunError> {
    state.recent.push_back(t);
    if state.recent.len() > CHATTER_EVENTS {
        state.recent.pop_front();
    }
    let what: Vec<&str> = crossed.iter().map(|(_, s, _)| s.as_str()).collect();
    let span = CHATTER_SPAN * t.abs().max(1.0);
    let first = state.recent.front().copied().unwrap_or(t);
    if state.recent.len() == CHATTER_EVENTS && t - first <= span {
        return Err(RunError::new(
            CHATTERING,
            t,
            format!(
                "chattering at t = {t}: {CHATTER_EVENTS} events in {:e} s (the last: {})",
                t - first,
                what.join(", ")
            ),
        )
        .note("a relation switches back and forth at every step")
        .hint("the results up to here are kept; add hysteresis to the condition, or smooth the switch"));
    }
    for (r, text, value) in crossed {
        let times = state.crossings.entry((*r, *value)).or_default();
        times.push_back(t);
        if times.len() > ZENO_EVENTS {
            times.pop_front();
        }
        if times.len() < ZENO_EVENTS {
            continue;
        }
        let gaps: Vec<f64> = times.iter().zip(times.iter().skip(1)).map(|(a, b)| b - a).collect();
        let shrinking = gaps.windows(2).all(|w| w[1] < w[0]);
        let last = gaps.last().copied().unwrap_or(f64::INFINITY);
        if shrinking && last <= ZENO_GAP * t.abs().max(1.0) {
            // Where they accumulate, if the gaps shrink geometrically.
            let q = last / gaps[gaps.len() - 2];
            let limit = t + last * q / (1.0 - q);
            return Err(RunError::new(
                CHATTERING,
                t,
                format!(
                    "Zeno behaviour at t = {t}: `{text}` became {value} {ZENO_EVENTS} times in a row, ever faster (the last {last:e} s apart); the events accumulate near t = {limit}"
                ),
            )
            .note("an infinite number of events before a finite time (a ball bouncing ever lower): no integrator can pass that point, and going on would miss events")
            .hint("the results up to here are kept; stop the run before that time, or let the model come to rest (say, end the bounce once the impact speed is below a threshold)"));
        }
    }
    Ok(())
}
