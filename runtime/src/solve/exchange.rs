//! Model Exchange on the runtime's tape: the compiled model as an ODE in
//! its states, for an importer (an FMU's host) that integrates the states
//! itself.
//!
//! In: a [`Simulator`] and an [`Experiment`] — its consistent start
//! ([`Simulator::initial_point`], so parameter overrides and whatever else
//! the experiment carries apply) is the first point — and then, from the
//! importer, the time and the states. Out: the states' derivatives and the
//! algebraic unknowns at that point, solved from F(t, x, x′, z) = 0 by
//! Newton's method on the Simulator's specialized tape (its residual
//! program and the analytic Jacobian ∂F/∂(x′, z), factorized by
//! `sparse::SparseFactor`); the event indicators; every recorded
//! variable.
//!
//! Relations follow FMI 2's Model Exchange. Between events they hold the
//! values they took at the last event (the tape's `modes`, as between
//! IDA's roots in [`crate::simulate`]), so the equations the importer
//! integrates are smooth; the event indicators (`lhs − rhs` of every
//! relation outside `noEvent`) show where one would switch; at an event,
//! [`Exchange::event_update`] lets them take their values at the current
//! point, and the importer repeats it until nothing changes (event
//! iteration). A model with `when`s and `pre` (a hybrid one) has its
//! discrete part on the tape as a session has (`events.rs`): its events
//! of the start run in [`Exchange::new`], and one `event_update` runs the
//! whole event iteration of §8.6 at the importer's event, with the
//! Exchange as the host whose Newton solve is step 1 (settling a singular
//! system's undetermined split afresh, as a session does); its `reinit`s set
//! the states ([`Exchange::states_changed`]), a `terminate` is
//! [`Exchange::terminated`].
//!
//! Must not: integrate or decide when an event happens (the importer
//! does), switch a relation anywhere but in `event_update`, evaluate with
//! the expression pool (the tape only), or panic on any input: a bad
//! argument or a point where the equations have no solution is an error
//! message.

use crate::error::{Error, ExchangeError, InvalidValue, ModelError, NameError};
use crate::report::RunError;
use crate::simulate::{column_value, Column, Experiment, Inputs, Simulator};
use crate::solve::consistent::Split;
use crate::solve::events::{self, EventHost, EventPlan, EventState};
use crate::solve::sparse::{FactorError, SparseFactor};
use crate::solve::tape::Tape;
use std::sync::Arc;
use vib_compiler::VarId;

/// The programs of the Exchange's tape.
const RESIDUALS: usize = 0;
/// Only ∂F/∂x′ and ∂F/∂z: Newton does not need ∂F/∂x.
const JACOBIAN: usize = 1;
const OUTPUTS: usize = 2;
// Program 3 is the discrete part's (`events::EVENTS`), empty for a model
// without `when`s or `pre`.
/// ∂F/∂x, for directional derivatives only.
const JACOBIAN_X: usize = 4;

/// Newton's convergence test, per unknown: |error| ≤ RTOL·|w| + ATOL
/// (nominal values 1). Far below any importer's tolerance, so that the
/// derivatives it integrates are the model's to rounding.
const RTOL: f64 = 1e-10;
const ATOL: f64 = 1e-10;
/// Newton's method proper (a factorization per iteration) converges
/// quadratically near a solution; this many iterations allow for a start
/// some way off.
const MAX_ITERATIONS: usize = 30;
/// The chord method with a factorization from an earlier point: if it has
/// not converged in this many, a fresh factorization is cheaper.
const MAX_CHORD_ITERATIONS: usize = 6;
/// A Newton step with a fresh Jacobian that has stopped shrinking
/// quadratically is rounding noise: accepted if within this many
/// tolerances (1e-7 relative), for unknowns near zero beside large terms.
const ROUNDING_FLOOR: f64 = 1e3;
/// Event iterations without a fixed point before giving up (relations
/// that keep switching one another would loop the importer forever).
const MAX_EVENT_ITERATIONS: usize = 100;

/// The model as an ODE in its states at the importer's (t, x), with the
/// relations held between events. See the module documentation.
pub struct Exchange {
    ns: usize,
    tape: Tape,
    residuals: Vec<u32>,
    /// ∂F/∂w for w = (x′, z): (row, column of w, register).
    jacobian: Vec<(usize, usize, u32)>,
    /// ∂F/∂x: (row, state, register).
    f_x: Vec<(usize, usize, u32)>,
    columns: Vec<Column>,
    /// The states' names, then the algebraic unknowns' (for messages).
    unknown_names: Vec<String>,
    lu: SparseFactor,
    /// Must the Jacobian be factorized again before it is used (the
    /// relations switched, so it may be another matrix)?
    refactor: bool,
    t: f64,
    /// (x, z): the importer's states, then the algebraic unknowns.
    y: Vec<f64>,
    /// (x′, unused): the tape reads the states' derivatives here.
    yp: Vec<f64>,
    /// Are x′ and z solved for the current (t, x) and modes?
    solved: bool,
    values: Vec<f64>,
    values_current: bool,
    indicators: Vec<f64>,
    /// The indicators at the last event (or the start): a relation whose
    /// indicator has changed sign since, or reached zero, has crossed.
    at_last_event: Vec<f64>,
    /// Which side each relation is on (±1), for one whose indicator is
    /// zero at the last event: the side it crossed to (0: not known).
    side: Vec<f64>,
    /// The model's top-level inputs, which the importer sets.
    inputs: Option<Inputs>,
    nominals: Vec<f64>,
    /// Event updates in a row that changed a relation.
    event_iterations: usize,
    /// Newton's workspace: the residuals and the step.
    r: Vec<f64>,
    dw: Vec<f64>,
    /// The discrete part (`when`s, `pre` values; empty for a continuous
    /// model), its state between events, and the relations' text.
    plan: Arc<EventPlan>,
    discrete: EventState,
    relation_texts: Arc<Vec<String>>,
    /// Did the last event set a state (`reinit`)?
    states_changed: bool,
}

/// How a Newton iteration ended.
enum Newton {
    Converged,
    Failed(String),
}

impl Exchange {
    /// At the consistent initial point of `exp`, with the relations'
    /// values there.
    pub fn new(sim: &mut Simulator, exp: &Experiment) -> Result<Exchange, Error> {
        let hybrid = sim.is_hybrid();
        let plan = sim.event_plan();
        let relation_texts = sim.relation_texts();
        let (values, y, yp) = sim.initial_point(exp)?;
        let low = sim.lowered();
        let (ns, n) = (low.ns, low.unknown_names.len());
        if y.len() != n || yp.len() != n || low.residuals.len() != n {
            return Err(ModelError::Sizes { residuals: low.residuals.len(), unknowns: y.len() }.into());
        }
        // Column k < ns of ∂F/∂w is ∂F/∂x′_k, column k ≥ ns is ∂F/∂z_k:
        // the y′ entries of the states and the y entries of the rest.
        let jacobian: Vec<(usize, usize, u32)> =
            low.jacobian.iter().filter(|j| j.3 == (j.1 < ns)).map(|j| (j.0, j.1, j.2)).collect();
        let columns: Vec<Column> = low.outputs.iter().map(|(_, c)| c.clone()).collect();
        let shown: Vec<u32> =
            columns.iter().filter_map(|c| if let Column::Reg(r, _) = c { Some(*r) } else { None }).collect();
        // ∂F/∂x: the y entries of the state columns.
        let f_x: Vec<(usize, usize, u32)> =
            low.jacobian.iter().filter(|j| !j.3 && j.1 < ns).map(|j| (j.0, j.1, j.2)).collect();
        let groups = vec![
            low.residuals.to_vec(),
            jacobian.iter().map(|j| j.2).collect(),
            shown,
            if hybrid { low.template.group(events::EVENTS).to_vec() } else { Vec::new() },
            f_x.iter().map(|j| j.2).collect(),
        ];
        // No relation is decided in advance (IDA decides `time > c` for
        // c before the start): the importer moves time, and the number of
        // event indicators must not depend on the start time.
        let inputs = Inputs::of(low.model, &values);
        let mut live = Inputs::vars(&inputs);
        let tape = if hybrid {
            live.extend(plan.held.iter().copied());
            low.template.specialize_hybrid(&values, f64::NEG_INFINITY, Some(groups), &live)
        } else {
            low.template.specialize_live(&values, f64::NEG_INFINITY, Some(groups), &live)
        };
        let mut exchange = Exchange {
            ns,
            tape,
            residuals: low.residuals.to_vec(),
            jacobian,
            f_x,
            lu: SparseFactor::new(n, Some(low.matching.to_vec())),
            refactor: true,
            unknown_names: low.unknown_names.to_vec(),
            values: Vec::with_capacity(columns.len()),
            columns,
            t: exp.start,
            y,
            yp,
            solved: false,
            values_current: false,
            indicators: Vec::new(),
            at_last_event: Vec::new(),
            side: Vec::new(),
            inputs,
            nominals: low.nominals[..ns].iter().map(|n| n.unwrap_or(1.0)).collect(),
            event_iterations: 0,
            r: vec![0.0; n],
            dw: vec![0.0; n],
            discrete: EventState::new(&plan, false),
            plan,
            relation_texts,
            states_changed: false,
        };
        exchange.indicators = vec![0.0; exchange.tape.n_relations()];
        exchange.capture_modes();
        if hybrid {
            // The events of the start (specification §8.6), as a session
            // runs them: the importer finds the model at their end.
            exchange.with_discrete(|x, plan, discrete| events::initialize(plan, discrete, x))?;
        }
        exchange.at_last_event = exchange.event_indicators()?.to_vec();
        exchange.side = exchange.at_last_event.iter().map(|z| if *z == 0.0 { 0.0 } else { z.signum() }).collect();
        Ok(exchange)
    }

    /// How many event indicators an Exchange of `sim` has (for the FMU's
    /// model description; the same for every experiment).
    pub fn indicator_count(sim: &Simulator) -> usize {
        sim.lowered().template.n_relations()
    }

    /// The current time.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Moves to time `t` (the states stay).
    pub fn set_time(&mut self, t: f64) -> Result<(), Error> {
        if !t.is_finite() {
            return Err(InvalidValue::Time(t).into());
        }
        if t != self.t {
            self.t = t;
            self.moved();
        }
        Ok(())
    }

    /// Sets the states (in [`Exchange::state_names`] order).
    pub fn set_states(&mut self, x: &[f64]) -> Result<(), Error> {
        if x.len() != self.ns {
            return Err(InvalidValue::StateCount { given: x.len(), states: self.ns }.into());
        }
        if let Some(k) = x.iter().position(|v| !v.is_finite()) {
            return Err(InvalidValue::State { name: self.unknown_names[k].clone(), value: x[k] }.into());
        }
        if x != &self.y[..self.ns] {
            self.y[..self.ns].copy_from_slice(x);
            self.moved();
        }
        Ok(())
    }

    /// Sets a top-level `input` of the model to `x` (the relations stay
    /// held; the unknowns are solved again).
    pub fn set_input(&mut self, var: VarId, x: f64) -> Result<(), Error> {
        let Some(inputs) = &mut self.inputs else { return Err(NameError::NoInputs.into()) };
        if inputs.set(var, x, &mut self.tape)? {
            self.moved();
            self.refactor = true;
        }
        Ok(())
    }

    /// The current value of a top-level input.
    pub fn input(&self, var: VarId) -> Option<f64> {
        self.inputs.as_ref()?.value(var)
    }

    /// The current states.
    pub fn states(&self) -> &[f64] {
        &self.y[..self.ns]
    }

    /// The states' names, in the order of the states.
    pub fn state_names(&self) -> &[String] {
        &self.unknown_names[..self.ns]
    }

    /// The states' nominal values: the `nominal` of their variables (the
    /// smallest in an alias set), else 1.
    pub fn nominals(&self) -> &[f64] {
        &self.nominals
    }

    /// The states' derivatives at the current point, with the relations
    /// held (solved when first asked for after a move).
    pub fn derivatives(&mut self) -> Result<&[f64], Error> {
        self.solve()?;
        Ok(&self.yp[..self.ns])
    }

    /// How many event indicators there are.
    pub fn n_event_indicators(&self) -> usize {
        self.indicators.len()
    }

    /// The event indicators at the current point: `lhs − rhs` of every
    /// relation outside `noEvent`, in the tape's order. A change of sign
    /// is where a relation would switch.
    pub fn event_indicators(&mut self) -> Result<&[f64], Error> {
        self.solve()?;
        self.tape.run_roots(self.t, &self.y, &self.yp);
        self.tape.root_values(&mut self.indicators);
        Ok(&self.indicators)
    }

    /// Every recorded variable at the current point, in
    /// [`Simulator::variable_names`] order.
    pub fn values(&mut self) -> Result<&[f64], Error> {
        self.solve()?;
        if !self.values_current {
            self.tape.run_program(OUTPUTS, self.t, &self.y, &self.yp);
            let (y, tape) = (&self.y, &self.tape);
            self.values.clear();
            self.values.extend(self.columns.iter().map(|c| column_value(c, y, tape)));
            self.values_current = true;
        }
        Ok(&self.values)
    }

    /// The directional derivative of the unknowns w = (x′, z) along a
    /// change `dx` of the states, at the current point with the relations
    /// held: dw = −(∂F/∂w)⁻¹ (∂F/∂x) dx, from the analytic Jacobian.
    pub fn directional_derivatives(&mut self, dx: &[f64]) -> Result<Vec<f64>, Error> {
        if dx.len() != self.ns {
            return Err(InvalidValue::SeedCount { given: dx.len(), states: self.ns }.into());
        }
        self.solve()?;
        let n = self.r.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        // A factorization made here (the last may be a chord's, from an
        // earlier point).
        self.factorize()?;
        self.tape.run_program(JACOBIAN_X, self.t, &self.y, &self.yp);
        let mut b = vec![0.0; n];
        for &(row, col, reg) in &self.f_x {
            b[row] -= self.tape.reg(reg) * dx[col];
        }
        let mut dw = vec![0.0; n];
        if !self.lu.solve(&b, &mut dw) {
            return Err(ExchangeError::Singular { t: None }.into());
        }
        Ok(dw)
    }

    /// Recorded variable `k`'s directional derivative, from the states'
    /// change `dx` and the unknowns' `dw`: `None` for one computed by an
    /// expression (an observed variable), whose derivative the tape does
    /// not carry.
    pub fn variable_derivative(&self, k: usize, dx: &[f64], dw: &[f64]) -> Option<f64> {
        match self.columns.get(k)? {
            Column::Y(i, sign) if *i < self.ns => Some(sign * dx.get(*i)?),
            Column::Y(i, sign) => Some(sign * dw.get(*i)?),
            _ => None,
        }
    }

    /// The state that recorded variable `k` is (with its sign: ±1), if it
    /// is one.
    pub fn state_of_variable(&self, k: usize) -> Option<(usize, f64)> {
        match self.columns.get(k)? {
            Column::Y(i, sign) if *i < self.ns => Some((*i, *sign)),
            _ => None,
        }
    }

    /// An event: the relations take their values at the current point.
    /// Returns whether any changed; then the unknowns are solved again with
    /// the new values, and the caller repeats until nothing changes.
    ///
    /// A relation whose indicator has changed sign since the last event, or
    /// reached zero, takes the value past its crossing: an importer
    /// reports the event at the root, where `time > 0.5` is still false at
    /// t = 0.5. One that sits on zero keeps its value; the others take
    /// their values at the current point.
    pub fn event_update(&mut self) -> Result<bool, Error> {
        if self.plan.is_empty() {
            return self.relations_update().map(|(changed, _)| changed);
        }
        // A model with `when`s: the left limits first, then the relations
        // that crossed switch and the event iteration runs to its end here
        // (so one call suffices: the importer is told no more are needed).
        self.solve()?;
        let x = self.y[..self.ns].to_vec();
        self.with_discrete(|ex, plan, discrete| {
            let before = events::left_limits(plan, discrete, ex);
            let (_, crossed) =
                ex.relations_update().map_err(|e| RunError::new(crate::report::SOLVER, ex.t, e.to_string()))?;
            let crossed: Vec<(usize, String)> =
                crossed.iter().map(|&k| events::crossing_text(&ex.tape, &ex.relation_texts, k)).collect();
            events::iterate(plan, discrete, ex, events::Cause::Crossed(&crossed), before)
        })?;
        self.states_changed = self.y[..self.ns] != x[..];
        self.event_iterations = 0;
        self.solved = true;
        self.values_current = false;
        // The indicators where the integration goes on from.
        let z = self.event_indicators()?.to_vec();
        for (k, now) in z.iter().enumerate() {
            self.at_last_event[k] = *now;
            if *now != 0.0 {
                self.side[k] = now.signum();
            }
        }
        Ok(false)
    }

    /// Did the last [`Exchange::event_update`] set a state (a `reinit`)?
    pub fn states_changed(&self) -> bool {
        self.states_changed
    }

    /// The `terminate` that fired, if one did: its time and message.
    pub fn terminated(&self) -> Option<&(f64, String)> {
        self.discrete.terminated.as_ref()
    }

    /// Runs `f` on the discrete part with the Exchange as its host.
    fn with_discrete(
        &mut self,
        f: impl FnOnce(&mut Exchange, &EventPlan, &mut EventState) -> Result<(), RunError>,
    ) -> Result<(), Error> {
        let plan = self.plan.clone();
        let mut discrete = std::mem::take(&mut self.discrete);
        let result = f(self, &plan, &mut discrete);
        self.discrete = discrete;
        result.map_err(Error::from)
    }

    /// The relations take their values at the current point (see
    /// [`Exchange::event_update`]): whether any changed, and the
    /// indicators (roots) that crossed.
    fn relations_update(&mut self) -> Result<(bool, Vec<usize>), Error> {
        self.solve()?;
        let z = self.event_indicators()?.to_vec();
        let mut crossed_roots = Vec::new();
        let before = self.tape.modes.clone();
        let held: Vec<bool> = (0..z.len()).map(|k| self.tape.held_value(k)).collect();
        self.capture_modes();
        for (k, &now) in z.iter().enumerate() {
            let (then, side) = (self.at_last_event[k], self.side[k]);
            let crossed = if then != 0.0 {
                (then < 0.0 && now >= 0.0) || (then > 0.0 && now <= 0.0)
            } else {
                now != 0.0 && side != 0.0 && now.signum() != side
            };
            let rising = if then != 0.0 { now > then } else { now > 0.0 };
            if crossed {
                self.tape.cross(k, rising);
                crossed_roots.push(k);
            } else if now == 0.0 {
                self.tape.hold(k, held[k]);
            }
            self.at_last_event[k] = now;
            // On zero, the side it came to zero from the other side of.
            self.side[k] = match (now == 0.0, crossed) {
                (false, _) => now.signum(),
                (true, true) => {
                    if rising {
                        1.0
                    } else {
                        -1.0
                    }
                }
                (true, false) => side,
            };
        }
        if self.tape.modes == before {
            self.event_iterations = 0;
            return Ok((false, crossed_roots));
        }
        self.event_iterations += 1;
        if self.event_iterations > MAX_EVENT_ITERATIONS {
            return Err(ExchangeError::EventIteration { t: self.t, updates: MAX_EVENT_ITERATIONS }.into());
        }
        self.solved = false;
        self.values_current = false;
        self.refactor = true;
        Ok((true, crossed_roots))
    }

    /// The relations' values at the current point become the held ones.
    fn capture_modes(&mut self) {
        self.tape.held = false;
        self.tape.run(self.t, &self.y, &self.yp);
        self.tape.capture_modes();
        self.tape.held = true;
    }

    /// (t, x) changed: the unknowns and values are stale.
    fn moved(&mut self) {
        self.solved = false;
        self.values_current = false;
        self.event_iterations = 0;
    }

    /// Solves F(t, x, x′, z) = 0 for w = (x′, z) from the previous
    /// solution: first with the last factorization (the Jacobian changes
    /// little between an importer's calls), then, if that does not
    /// converge, with one made here.
    fn solve(&mut self) -> Result<(), Error> {
        self.solve_with(Split::Kept)
    }

    /// [`Exchange::solve`], settling what a singular ∂F/∂(x′, z) leaves
    /// undetermined as `split` says (at an event: afresh).
    fn solve_with(&mut self, split: Split) -> Result<(), Error> {
        if self.solved {
            return Ok(());
        }
        if self.r.is_empty() {
            self.solved = true;
            return Ok(());
        }
        let guess = self.unknowns();
        if self.lu.is_factored() && !self.refactor && split == Split::Kept {
            if let Newton::Converged = self.newton(false, split) {
                self.solved = true;
                return Ok(());
            }
            self.set_unknowns(&guess);
        }
        self.factorize()?;
        match self.newton(true, split) {
            Newton::Converged => {
                self.solved = true;
                Ok(())
            }
            Newton::Failed(why) => {
                // Start again from the last solution, with a Jacobian made there.
                self.set_unknowns(&guess);
                self.refactor = true;
                Err(ExchangeError::Unsolved { t: self.t, why }.into())
            }
        }
    }

    /// Newton's iteration. `fresh`: the factorization was made at the
    /// starting point and is made again at every iterate (Newton's method
    /// proper, for when the last one did not do); else the chord method
    /// with the factorization as it is, given up when it contracts slowly
    /// (IDA's convergence-rate test).
    fn newton(&mut self, fresh: bool, split: Split) -> Newton {
        let mut previous = f64::NAN;
        let limit = if fresh { MAX_ITERATIONS } else { MAX_CHORD_ITERATIONS };
        for k in 0..limit {
            if fresh && k > 0 {
                if let Err(why) = self.factorize() {
                    return Newton::Failed(why.to_string());
                }
            }
            if let Err(why) = self.evaluate_residuals() {
                return Newton::Failed(why.to_string());
            }
            if !self.lu.solve(&self.r, &mut self.dw) {
                return Newton::Failed(ExchangeError::Singular { t: None }.to_string());
            }
            // The step lands on the minimum-norm solution (see `min_norm`).
            if let Some(f) = self.lu.min_norm().filter(|_| split == Split::Least) {
                f.add_null_component(&self.unknowns(), &mut self.dw);
            }
            let (norm, worst) = self.apply_step();
            if !norm.is_finite() {
                return Newton::Failed(format!("Newton's step in {} is not finite", self.unknown_name(worst)));
            }
            let rate = norm / previous;
            let converged = norm == 0.0
                || (k == 0 && norm <= 1.0)
                || (k > 0 && rate < 1.0 && norm * rate / (1.0 - rate) <= 1.0)
                || (fresh && k > 0 && rate >= 0.5 && norm <= ROUNDING_FLOOR);
            if converged {
                return Newton::Converged;
            }
            if !fresh && k > 0 && rate > 0.9 {
                return Newton::Failed("the chord iteration diverges".into());
            }
            previous = norm;
        }
        Newton::Failed(format!("Newton's method did not converge in {limit} iterations"))
    }

    /// The residuals at the current iterate into `r`.
    fn evaluate_residuals(&mut self) -> Result<(), Error> {
        self.tape.run_program(RESIDUALS, self.t, &self.y, &self.yp);
        for (ri, reg) in self.r.iter_mut().zip(&self.residuals) {
            *ri = self.tape.reg(*reg);
        }
        match self.r.iter().position(|v| !v.is_finite()) {
            None => Ok(()),
            Some(row) => Err(ExchangeError::Residual { row, value: self.r[row] }.into()),
        }
    }

    /// w ← w − dw; the step's weighted max norm and where it is largest.
    fn apply_step(&mut self) -> (f64, usize) {
        let ns = self.ns;
        let (mut norm, mut worst) = (0.0f64, 0);
        for (k, d) in self.dw.iter().enumerate() {
            let w = if k < ns { &mut self.yp[k] } else { &mut self.y[k] };
            *w -= d;
            let scaled = d.abs() / (RTOL * w.abs() + ATOL);
            // NaN wins, so that a non-finite step is seen.
            if scaled > norm || scaled.is_nan() {
                norm = scaled;
                worst = k;
            }
        }
        (norm, worst)
    }

    /// Evaluates ∂F/∂(x′, z) at the current iterate and factorizes it.
    fn factorize(&mut self) -> Result<(), Error> {
        self.tape.run_program(JACOBIAN, self.t, &self.y, &self.yp);
        let (tape, entries) = (&self.tape, &self.jacobian);
        let result = self.lu.factorize(|out| {
            for &(row, col, reg) in entries {
                out(row, col, tape.reg(reg));
            }
        });
        self.refactor = false;
        match result {
            Ok(()) => Ok(()),
            Err(FactorError::Singular) => Err(ExchangeError::Singular { t: Some(self.t) }.into()),
            Err(FactorError::Invalid) => Err(ModelError::Unfactorizable.into()),
        }
    }

    /// w = (x′, z), copied.
    fn unknowns(&self) -> Vec<f64> {
        self.yp[..self.ns].iter().chain(&self.y[self.ns..]).copied().collect()
    }

    fn set_unknowns(&mut self, w: &[f64]) {
        let ns = self.ns;
        self.yp[..ns].copy_from_slice(&w[..ns]);
        self.y[ns..].copy_from_slice(&w[ns..]);
    }

    /// The name of unknown k of w: `der(x)` for a state, else its own.
    fn unknown_name(&self, k: usize) -> String {
        match self.unknown_names.get(k) {
            Some(name) if k < self.ns => format!("der({name})"),
            Some(name) => name.clone(),
            None => format!("unknown {k}"),
        }
    }
}

/// The event iteration of a model with `when`s runs on the Exchange's own
/// point: step 1 is its Newton solve, with everything discrete held.
impl EventHost for Exchange {
    fn point(&mut self) -> (&mut Tape, f64, &mut [f64], &mut [f64]) {
        (&mut self.tape, self.t, &mut self.y, &mut self.yp)
    }
    fn solve_again(&mut self) -> Result<(), RunError> {
        self.solved = false;
        self.values_current = false;
        self.refactor = true;
        self.solve_with(Split::Least).map_err(|e| RunError::new(crate::report::SOLVER, self.t, e.to_string()))
    }
    fn solve_at(&mut self, t: f64, y: &mut [f64], yp: &mut [f64]) -> bool {
        let (t0, y0, yp0) = (self.t, self.y.clone(), self.yp.clone());
        self.t = t;
        self.y.copy_from_slice(y);
        self.solved = false;
        self.refactor = true;
        let ok = self.solve().is_ok();
        if ok {
            y.copy_from_slice(&self.y);
            yp.copy_from_slice(&self.yp);
        }
        (self.t, self.y, self.yp) = (t0, y0, yp0);
        self.solved = true;
        self.refactor = true;
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Compiled;

    fn compile(src: &str) -> Compiled {
        Compiled::from_source("t.vib", src).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The importer sets a top-level input: the derivatives follow at once
    /// (m v′ = u − c s − d v), and an input is all it can set this way.
    #[test]
    fn inputs_set_by_the_importer_drive_the_derivatives() {
        let c = compile(include_str!("../../../tests/models/driven.vib"));
        let mut ex = exchange(&c);
        let var = |n: &str| VarId(c.model.variables.iter().position(|v| v.name == n).unwrap() as u32);
        let names = ex.state_names().to_vec();
        let (is, iv) = (position(&names, "mass.s"), position(&names, "mass.v"));
        let mut x = vec![0.0; 2];
        (x[is], x[iv]) = (0.01, -0.2);
        ex.set_states(&x).unwrap();
        for u in [1.0, 3.0, -2.5] {
            ex.set_input(var("u"), u).unwrap();
            assert_eq!(ex.input(var("u")), Some(u));
            let a = ex.derivatives().unwrap()[iv];
            assert!((a - (u - 100.0 * 0.01 - 10.0 * -0.2)).abs() < 1e-12, "u = {u}: a = {a}");
        }
        assert!(ex.set_input(var("mass.s"), 1.0).unwrap_err().to_string().contains("not an input"));
    }

    /// A bouncing ball through Model Exchange, with the importer written
    /// here: RK4 steps (exact for free fall), an indicator's sign change
    /// located by bisection, then the event update. Derived here: impacts
    /// at t1 = √(2h0/g), then 2eⁿv1/g apart; at each, `reinit` reverses
    /// the speed to e times (the states jump, so `states_changed`), and
    /// `n` counts; the `terminate` after the third impact ends the run.
    #[test]
    fn a_bouncing_ball_runs_its_when_equations_in_event_updates() {
        let c = compile(
            "model Ball
  parameter Real e = 0.8;
  Real h(start = 1, fixed = true);
  Real v(start = 0, fixed = true);
  Integer n(start = 0, fixed = true);
equation
  der(h) = v;
  der(v) = -9.81;
  when h < 0 then
    reinit(v, -e*pre(v));
    n = pre(n) + 1;
  end when;
  when n >= 3 then
    terminate(\"three bounces\");
  end when;
end Ball;
",
        );
        let mut sim = c.simulator();
        let mut ex = Exchange::new(&mut sim, &c.experiment()).unwrap();
        let names = ex.state_names().to_vec();
        let (ih, iv) = (position(&names, "h"), position(&names, "v"));
        let variables: Vec<String> = sim.variable_names().map(String::from).collect();
        let n_col = position(&variables, "n");
        let (g, e) = (9.81f64, 0.8f64);
        let v1 = (2.0 * g).sqrt();
        let mut expected = (2.0 / g).sqrt();
        // Free fall from (t, h, v) over dt (what RK4 gives exactly).
        let fall = |h: f64, v: f64, dt: f64| (h + v * dt - 0.5 * g * dt * dt, v - g * dt);
        let (mut t, dt) = (0.0, 1e-3);
        let mut impacts = 0;
        while ex.terminated().is_none() && t < 5.0 {
            let x = ex.states().to_vec();
            let z0 = ex.event_indicators().unwrap().to_vec();
            let (h1, v1_) = fall(x[ih], x[iv], dt);
            let mut next = x.clone();
            (next[ih], next[iv]) = (h1, v1_);
            ex.set_time(t + dt).unwrap();
            ex.set_states(&next).unwrap();
            let z1 = ex.event_indicators().unwrap().to_vec();
            if !z0.iter().zip(&z1).any(|(a, b)| (*a > 0.0) != (*b > 0.0)) {
                t += dt;
                continue;
            }
            // Bisection on the step for the indicator that changed sign.
            let k = z0.iter().zip(&z1).position(|(a, b)| (*a > 0.0) != (*b > 0.0)).unwrap();
            let (mut lo, mut hi) = (0.0, dt);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                let (hm, vm) = fall(x[ih], x[iv], mid);
                let mut xm = x.clone();
                (xm[ih], xm[iv]) = (hm, vm);
                ex.set_time(t + mid).unwrap();
                ex.set_states(&xm).unwrap();
                if (ex.event_indicators().unwrap()[k] > 0.0) == (z0[k] > 0.0) {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            let (hr, vr) = fall(x[ih], x[iv], hi);
            let mut xr = x.clone();
            (xr[ih], xr[iv]) = (hr, vr);
            t += hi;
            ex.set_time(t).unwrap();
            ex.set_states(&xr).unwrap();
            assert!(!ex.event_update().unwrap(), "one update runs the whole event iteration");
            if !ex.states_changed() {
                // The indicator crossing back (h is a rounding error below 0
                // after the impact, then rises): no `when` fires.
                assert!(vr > 0.0, "only the rise after an impact switches nothing, at {t}");
                continue;
            }
            impacts += 1;
            assert!((t - expected).abs() < 1e-9, "impact {impacts} at {t}, expected {expected}");
            let arriving = -e.powi(impacts - 1) * v1;
            assert!((vr - arriving).abs() < 1e-9 && (ex.states()[iv] + e * arriving).abs() < 1e-9);
            assert_eq!(ex.values().unwrap()[n_col], impacts as f64);
            expected += 2.0 * e.powi(impacts) * v1 / g;
        }
        assert_eq!(impacts, 3);
        let (at, message) = ex.terminated().expect("terminated");
        assert!((at - t).abs() < 1e-12 && message == "three bounces", "{at} {message}");
    }

    /// Two frictions (3 N and 1 N) stop a mass (m = 2) sliding at 2 m/s,
    /// through Model Exchange with an importer written here (RK4, exact
    /// for the constant deceleration). Derived here: v = 2 − 2t, at rest
    /// from t = 1; at rest, unloaded, both friction forces are zero — the
    /// event update takes the split of the holding forces afresh (least
    /// norm), not the one nearest the sliding forces 3 N and 1 N, which
    /// would leave 1 N and −1 N pulling against each other.
    #[test]
    fn friction_that_stops_an_unloaded_mass_holds_it_with_no_force_after_the_event_update() {
        let c = compile(crate::library_hybrid_tests::TWO_FRICTIONS_COAST);
        let mut sim = c.simulator();
        let mut ex = Exchange::new(&mut sim, &c.experiment()).unwrap_or_else(|e| panic!("{e}"));
        let variables: Vec<String> = sim.variable_names().map(String::from).collect();
        let column = |name: &str| position(&variables, name);
        let (v, fs, fw) = (column("mass.v"), column("strong.f"), column("weak.f"));
        let rk4 = |ex: &mut Exchange, t: f64, dt: f64| {
            let x = ex.states().to_vec();
            let slope = |ex: &mut Exchange, at: f64, x: &[f64]| {
                ex.set_time(at).unwrap();
                ex.set_states(x).unwrap();
                ex.derivatives().unwrap().to_vec()
            };
            let shifted = |k: &[f64], h: f64| -> Vec<f64> { x.iter().zip(k).map(|(a, b)| a + h * b).collect() };
            let k1 = slope(ex, t, &x);
            let k2 = slope(ex, t + dt / 2.0, &shifted(&k1, dt / 2.0));
            let k3 = slope(ex, t + dt / 2.0, &shifted(&k2, dt / 2.0));
            let k4 = slope(ex, t + dt, &shifted(&k3, dt));
            let next: Vec<f64> =
                (0..x.len()).map(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])).collect();
            ex.set_time(t + dt).unwrap();
            ex.set_states(&next).unwrap();
        };
        // To 1 − 1e-9 s, sliding; then a step across the stop.
        let mut t = 0.0;
        for step in [0.25, 0.25, 0.25, 0.25 - 1e-9, 2e-9] {
            rk4(&mut ex, t, step);
            t += step;
            let speed = ex.values().unwrap()[v];
            if t < 1.0 {
                assert!((speed - (2.0 - 2.0 * t)).abs() < 1e-9, "t = {t}: v = {speed}");
            }
        }
        assert!(ex.values().unwrap()[v] < 0.0, "the step crossed the stop");
        ex.event_update().unwrap();
        for at in [t, t + 0.5] {
            ex.set_time(at).unwrap();
            let values = ex.values().unwrap();
            assert!(values[v].abs() < 1e-8, "t = {at}: v = {}", values[v]);
            assert!(
                values[fs].abs() < 1e-9 && values[fw].abs() < 1e-9,
                "t = {at}: the resting mass is held by {} N and {} N",
                values[fs],
                values[fw]
            );
        }
    }

    fn exchange(c: &Compiled) -> Exchange {
        Exchange::new(&mut c.simulator(), &c.experiment()).unwrap_or_else(|e| panic!("{e}"))
    }

    fn position(names: &[String], name: &str) -> usize {
        names.iter().position(|n| n == name).unwrap_or_else(|| panic!("no `{name}` in {names:?}"))
    }

    /// The seed's Example 1: at any (t, s, v), s′ = v and
    /// m v′ = F0 cos(ω t) − c v − k s, written out here; with the spring's
    /// c set through the experiment, the new k applies.
    #[test]
    fn example1_derivatives_follow_the_equation_of_motion() {
        let c = compile(include_str!("../../../examples/spring_mass_damper.vib"));
        for k in [1000.0, 2000.0] {
            let mut exp = c.experiment();
            exp.parameters = vec![(c.parameter("springDamper.c").unwrap(), k)];
            let mut sim = c.simulator();
            let mut ex = Exchange::new(&mut sim, &exp).unwrap();
            let names = ex.state_names().to_vec();
            let (is, iv) = (position(&names, "mass.s"), position(&names, "mass.v"));
            assert_eq!(ex.states()[is], 0.01, "the fixed start");
            assert_eq!(ex.states()[iv], 0.01);
            let variables: Vec<String> = sim.variable_names().map(String::from).collect();
            let (f_col, a_col) = (position(&variables, "force.f"), position(&variables, "mass.a"));
            let (m, d, f0, w) = (10.0, 100.0, 100.0, 8.16);
            for (t, s, v) in
                [(0.0, 0.01, 0.01), (0.3, -0.05, 0.2), (2.7, 0.11, -0.4), (9.9, 0.0, 0.0), (1.0, 3.0, -7.0)]
            {
                let mut x = vec![0.0; names.len()];
                x[is] = s;
                x[iv] = v;
                ex.set_time(t).unwrap();
                ex.set_states(&x).unwrap();
                let force = f0 * (w * t).cos();
                let a = (force - d * v - k * s) / m;
                let dx = ex.derivatives().unwrap().to_vec();
                assert!(
                    (dx[is] - v).abs() <= 1e-12 * (1.0 + v.abs()),
                    "k = {k}, t = {t}: s′ = {} against v = {v}",
                    dx[is]
                );
                assert!((dx[iv] - a).abs() <= 1e-10 * (1.0 + a.abs()), "k = {k}, t = {t}: v′ = {} against {a}", dx[iv]);
                let values = ex.values().unwrap();
                assert!((values[f_col] - force).abs() <= 1e-10 * f0, "force.f = {} against {force}", values[f_col]);
                assert!((values[a_col] - a).abs() <= 1e-10 * (1.0 + a.abs()), "mass.a = {} against {a}", values[a_col]);
            }
        }
    }

    /// `der(x) = if x > 0.5 then -1 else 1`: moved past the threshold
    /// without an event, the relation holds (the derivative keeps its
    /// branch) while the indicator x − 0.5 has changed sign; an event
    /// update switches it, and a second one finds nothing to do.
    #[test]
    fn relations_hold_between_events() {
        let c = compile("model Held\n  Real x(start = 0, fixed = true);\nequation\n  der(x) = if x > 0.5 then -1 else 1;\nend Held;\n");
        let mut ex = exchange(&c);
        assert_eq!(ex.n_event_indicators(), 1);
        assert_eq!(Exchange::indicator_count(&c.simulator()), 1, "what the model description says");
        assert_eq!(ex.derivatives().unwrap(), &[1.0]);
        assert_eq!(ex.event_indicators().unwrap(), &[-0.5]);
        ex.set_states(&[0.7]).unwrap();
        assert_eq!(ex.derivatives().unwrap(), &[1.0], "held: x > 0.5 is still false");
        assert!((ex.event_indicators().unwrap()[0] - 0.2).abs() < 1e-15, "the indicator has changed sign");
        assert!(ex.event_update().unwrap(), "the relation switches");
        assert_eq!(ex.derivatives().unwrap(), &[-1.0]);
        assert!(!ex.event_update().unwrap(), "nothing more to switch");
        // And back, again only at an event.
        ex.set_time(0.4).unwrap();
        ex.set_states(&[0.3]).unwrap();
        assert_eq!(ex.derivatives().unwrap(), &[-1.0]);
        assert!(ex.event_indicators().unwrap()[0] < 0.0);
        assert!(ex.event_update().unwrap());
        assert_eq!(ex.derivatives().unwrap(), &[1.0]);
        assert!(!ex.event_update().unwrap());
    }

    /// An importer reports an event at the root itself, where `time > 0.5`
    /// is still false at t = 0.5: the relation takes the value past its
    /// crossing, keeps it while its indicator sits on zero, and a later
    /// update there changes nothing. A recorded variable that is only a
    /// relation (`late`) switches with it.
    #[test]
    fn events_at_the_root_take_the_value_past_the_crossing() {
        let c = compile(
            r#"model Late
  Real x(start = 0, fixed = true);
  Boolean late = time > 0.5;
equation
  der(x) = if late then 1 else 0;
end Late;
"#,
        );
        let mut ex = exchange(&c);
        let late = c.simulator().variable_names().position(|n| n == "late").unwrap();
        ex.set_time(0.3).unwrap();
        assert_eq!(ex.derivatives().unwrap(), &[0.0]);
        assert!(!ex.event_update().unwrap(), "no crossing, and time > 0.5 is false at 0.3");
        ex.set_time(0.5).unwrap();
        assert_eq!(ex.event_indicators().unwrap(), &[0.0], "at the root");
        assert!(ex.event_update().unwrap(), "crossed: the value past the root");
        assert_eq!(ex.derivatives().unwrap(), &[1.0]);
        assert_eq!(ex.values().unwrap()[late], 1.0);
        assert!(!ex.event_update().unwrap(), "still on the root: kept");
        ex.set_time(0.8).unwrap();
        assert!(!ex.event_update().unwrap(), "past it, the same value");
        // Back to the root from above (as a state relation comes back): the
        // value past that crossing, false; then nothing more below it.
        ex.set_time(0.5).unwrap();
        assert!(ex.event_update().unwrap(), "crossed downwards to the root");
        assert_eq!(ex.derivatives().unwrap(), &[0.0]);
        ex.set_time(0.2).unwrap();
        assert!(!ex.event_update().unwrap());
    }

    /// A relation on a derivative, which only Newton's solution gives:
    /// after the first relation switches, the second sees the new der(x)
    /// only at the next update — event iteration, ended by an update that
    /// changes nothing.
    #[test]
    fn event_iteration_reaches_a_fixed_point() {
        let c = compile(
            r#"model Chained
  Real x(start = 0, fixed = true);
  Real y(start = 0, fixed = true);
equation
  der(x) = if x > 0.5 then -1 else 1;
  der(y) = if der(x) < 0 then 3 else 0;
end Chained;
"#,
        );
        let mut ex = exchange(&c);
        let names = ex.state_names().to_vec();
        let (ix, iy) = (position(&names, "x"), position(&names, "y"));
        assert_eq!(ex.n_event_indicators(), 2);
        let at = |ex: &mut Exchange| {
            let d = ex.derivatives().unwrap();
            (d[ix], d[iy])
        };
        assert_eq!(at(&mut ex), (1.0, 0.0));
        let mut x = vec![0.0; 2];
        x[ix] = 0.7;
        ex.set_states(&x).unwrap();
        assert_eq!(at(&mut ex), (1.0, 0.0), "both held");
        assert!(ex.event_update().unwrap());
        assert_eq!(at(&mut ex), (-1.0, 0.0), "the first switched; the second saw der(x) = 1");
        assert!(ex.event_update().unwrap());
        assert_eq!(at(&mut ex), (-1.0, 3.0));
        assert!(!ex.event_update().unwrap());
    }

    /// Bad arguments and points without a solution are errors, and the
    /// Exchange works again at a good point: z² = 1 − x has no real z for
    /// x > 1.
    #[test]
    fn bad_points_are_errors() {
        let c = compile(
            r#"model Root
  Real x(start = 0, fixed = true);
  Real z(start = 1);
equation
  der(x) = z;
  z^2 = 1 - x;
end Root;
"#,
        );
        let mut ex = exchange(&c);
        assert!(ex.set_states(&[1.0, 2.0]).unwrap_err().to_string().contains("2 states given, the model has 1"));
        assert!(ex.set_states(&[f64::NAN]).unwrap_err().to_string().contains("`x` is given as NaN"));
        assert!(ex.set_time(f64::INFINITY).unwrap_err().to_string().contains("not finite"));
        ex.set_states(&[2.0]).unwrap();
        let e = ex.derivatives().unwrap_err().to_string();
        assert!(e.contains("could not be solved for at t = 0"), "{e}");
        assert!(
            ex.values().is_err() && ex.event_indicators().is_err() && ex.event_update().is_err(),
            "everything needs the unknowns"
        );
        ex.set_states(&[0.75]).unwrap();
        assert!((ex.derivatives().unwrap()[0] - 0.5).abs() < 1e-12, "z = √(1 − 0.75) from the start's branch");
    }

    /// The chain of masses as its equations of motion, written out:
    /// link i pulls with f_i = k (s_i − s_{i−1}) + d (v_i − v_{i−1}) (the
    /// wall at s_0 = v_0 = 0), and m a_i = f_{i+1} − f_i with f_{N+1} the
    /// pull (10 N from t = 0.1). The accelerations at the states given.
    fn chain_accelerations(s: &[f64], v: &[f64], pull: f64) -> Vec<f64> {
        let (k, d, m) = (1000.0, 5.0, 1.0);
        let n = s.len();
        let link = |i: usize| if i == 0 { k * s[0] + d * v[0] } else { k * (s[i] - s[i - 1]) + d * (v[i] - v[i - 1]) };
        (0..n).map(|i| ((if i + 1 < n { link(i + 1) } else { pull }) - link(i)) / m).collect()
    }

    /// 200 masses (400 states, the sparse LU): the derivatives at states
    /// IDA reached agree with IDA's own accelerations there, and at any
    /// states with the equations of motion; the step force is held until
    /// the event update that switches it on.
    #[test]
    fn a_chain_of_masses_agrees_with_ida_and_its_equations() {
        let n = 200;
        let c = Compiled::from_source_with(
            "chain.vib",
            include_str!("../../../examples/mass_chain.vib"),
            &vib_compiler::Options { model: None, overrides: vec![format!("N={n}")], ..Default::default() },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let mut sim = c.simulator();
        let mut ex = Exchange::new(&mut sim, &c.experiment()).unwrap();
        assert_eq!(ex.states().len(), 2 * n);
        assert_eq!(ex.n_event_indicators(), Exchange::indicator_count(&sim));
        let names = ex.state_names().to_vec();
        let s_at: Vec<usize> = (1..=n).map(|i| position(&names, &format!("m[{i}].s"))).collect();
        let v_at: Vec<usize> = (1..=n).map(|i| position(&names, &format!("m[{i}].v"))).collect();
        // IDA to t = 2, tightly.
        let t_end = 2.0;
        let mut exp = c.experiment();
        exp.stop = t_end;
        exp.solver.rtol = 1e-10;
        exp.solver.atol = 1e-12;
        let mut session = sim.start(&exp).unwrap_or_else(|f| panic!("{f}"));
        session.advance_to(t_end).unwrap();
        let recorded: Vec<String> = session.names().to_vec();
        let values = session.values();
        let value = |name: String| values[position(&recorded, &name)];
        let s: Vec<f64> = (1..=n).map(|i| value(format!("m[{i}].s"))).collect();
        let v: Vec<f64> = (1..=n).map(|i| value(format!("m[{i}].v"))).collect();
        let a_ida: Vec<f64> = (1..=n).map(|i| value(format!("m[{i}].a"))).collect();
        let mut x = vec![0.0; 2 * n];
        for i in 0..n {
            x[s_at[i]] = s[i];
            x[v_at[i]] = v[i];
        }
        ex.set_time(t_end).unwrap();
        ex.set_states(&x).unwrap();
        let accelerations = |ex: &mut Exchange| -> Vec<f64> {
            let d = ex.derivatives().unwrap().to_vec();
            for i in 0..n {
                assert_eq!(d[s_at[i]], ex.states()[v_at[i]], "s′ = v");
            }
            v_at.iter().map(|k| d[*k]).collect()
        };
        // No event yet: the step still gives 0 N.
        let held = accelerations(&mut ex);
        let off = chain_accelerations(&s, &v, 0.0);
        let scale = off.iter().fold(1.0f64, |m, a| m.max(a.abs()));
        assert!(held.iter().zip(&off).all(|(a, b)| (a - b).abs() <= 1e-10 * scale), "held: the pull is still off");
        assert!(ex.event_update().unwrap(), "time > 0.1: the step switches");
        let on = accelerations(&mut ex);
        let scale = a_ida.iter().fold(0.0f64, |m, a| m.max(a.abs()));
        assert!(scale > 1.0, "the chain moves: {scale}");
        for i in 0..n {
            assert!((on[i] - a_ida[i]).abs() <= 1e-8 * scale, "m[{}].a = {} against IDA's {}", i + 1, on[i], a_ida[i]);
        }
        let written = chain_accelerations(&s, &v, 10.0);
        assert!(on.iter().zip(&written).all(|(a, b)| (a - b).abs() <= 1e-10 * scale), "the equations of motion");
        // Anywhere, not only where IDA went.
        let s: Vec<f64> = (0..n).map(|i| 0.01 * (i as f64).sin()).collect();
        let v: Vec<f64> = (0..n).map(|i| 0.1 * (3.0 * i as f64).cos()).collect();
        for i in 0..n {
            x[s_at[i]] = s[i];
            x[v_at[i]] = v[i];
        }
        ex.set_states(&x).unwrap();
        let got = accelerations(&mut ex);
        let written = chain_accelerations(&s, &v, 10.0);
        let scale = written.iter().fold(1.0f64, |m, a| m.max(a.abs()));
        for i in 0..n {
            assert!((got[i] - written[i]).abs() <= 1e-10 * scale, "m[{}].a = {} against {}", i + 1, got[i], written[i]);
        }
    }
}
