//! Linear growth, by counting: the mass chain (`examples/mass_chain.vib`)
//! compiled, reduced and lowered at N = 1,000 and N = 10,000, and every
//! size per flat equation compared between the two — the flat and reduced
//! systems, the expression pool, the tape, and the peak of the memory
//! allocated on the compiling thread. No timing: the counts and bytes are
//! the same on a loaded machine.
//!
//! In: the example model with `N` overridden. Out: assertions that each
//! per-equation size at N = 10,000 is within a constant factor of its
//! value at N = 1,000. Must not: time anything.
//!
//! The bytes are counted by this test binary's global allocator
//! ([`Counting`]), per thread (a thread's allocations minus its frees),
//! so that the other tests running at once do not count.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static CURRENT: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

/// The system allocator, counting each thread's bytes in use and their
/// peak (the unit tests' global allocator).
pub(crate) struct Counting;

fn count(bytes: isize) {
    // `try_with`: a thread being torn down may still free memory.
    let _ = CURRENT.try_with(|c| {
        let now = c.get() + bytes;
        c.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

// SAFETY: every call is forwarded to `System` with the caller's layout and
// pointer unchanged; counting touches only const-initialized thread-locals
// without destructors, which neither allocate nor unwind.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc`, passed on.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            count(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc_zeroed`, passed on.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            count(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract for `dealloc`: `ptr` came from this
        // allocator (that is, from `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) };
        count(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract for `realloc`, passed on.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            count(new_size as isize - layout.size() as isize);
        }
        p
    }
}

/// Starts measuring a peak on this thread: the bytes in use now.
fn start_peak() -> isize {
    let now = CURRENT.with(|c| c.get());
    PEAK.with(|p| p.set(now));
    now
}

/// The peak bytes in use on this thread since `start_peak` returned `base`,
/// above `base`.
fn peak_since(base: isize) -> f64 {
    (PEAK.with(|p| p.get()) - base).max(0) as f64
}

/// Runs `f` on a thread of its own declared to have the compiler's stack,
/// so that a compilation inside runs on it and its bytes are counted with
/// the rest (`compile_bytes` would otherwise start a thread of its own).
fn counted_with_the_compiler<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| {
        let worker = std::thread::Builder::new().stack_size(vib_compiler::COMPILER_STACK).spawn_scoped(s, || {
            vib_compiler::declare_stack(vib_compiler::COMPILER_STACK);
            f()
        });
        worker.expect("a thread starts").join().expect("the measurement runs")
    })
}

/// `examples/mass_chain.vib` with `n` masses, compiled (on this thread
/// when it was declared to have the compiler's stack, as in
/// [`counted_with_the_compiler`]).
fn mass_chain(n: usize) -> vib_compiler::FlatModel {
    let src = include_str!("../../examples/mass_chain.vib");
    let options = vib_compiler::Options { overrides: vec![format!("N={n}")], ..Default::default() };
    vib_compiler::compile_bytes("mass_chain.vib", src.as_bytes(), &options).model.expect("the chain compiles")
}

/// Sizes of the chain at one N, and the peak bytes of compiling, reducing
/// and lowering it (run inside [`counted_with_the_compiler`], so that the
/// front end's bytes count too).
#[derive(Debug)]
struct Sizes {
    flat_equations: f64,
    flat_variables: f64,
    reduced_unknowns: f64,
    /// Nodes inserted into the pool's hash-consing index by the reduction.
    pool_insertions: f64,
    /// Nodes the reduced system keeps (the pool compacted).
    pool_nodes: f64,
    /// Hash-consing lookups in the reduced system's pool, reduction and
    /// lowering.
    pool_lookups: f64,
    tape: f64,
    peak_bytes: f64,
}

fn chain(n: usize) -> Sizes {
    let base = start_peak();
    let model = mass_chain(n);
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    let sizes = (model.equations.len(), model.variables.len(), sys.states.len() + sys.algebraic.len(), sys.pool.len());
    let pool_insertions = sys.pool.insertions();
    let simulator = crate::Simulator::new(&model, sys);
    let tape = simulator.tape_len();
    let pool_lookups = simulator.system().pool.lookups();
    let peak_bytes = peak_since(base);
    drop(simulator);
    Sizes {
        flat_equations: sizes.0 as f64,
        flat_variables: sizes.1 as f64,
        reduced_unknowns: sizes.2 as f64,
        pool_insertions: pool_insertions as f64,
        pool_nodes: sizes.3 as f64,
        pool_lookups: pool_lookups as f64,
        tape: tape as f64,
        peak_bytes,
    }
}

/// One size read from [`Sizes`].
type Measure = fn(&Sizes) -> f64;

/// From N = 1,000 to N = 10,000 every size per flat equation stays within
/// 25 % (the fixed part — the library, the wall, the source — is spread
/// over ten times as many equations, so the ratios may fall, not rise),
/// and the flat equations themselves grow tenfold.
#[test]
fn the_mass_chain_grows_linearly_by_every_count() {
    let small = counted_with_the_compiler(|| chain(1_000));
    let large = counted_with_the_compiler(|| chain(10_000));
    let growth = large.flat_equations / small.flat_equations;
    assert!((growth - 10.0).abs() < 0.1, "flat equations: {small:?} against {large:?}");
    let per_equation = |f: Measure| (f(&small) / small.flat_equations, f(&large) / large.flat_equations);
    let checks: [(&str, Measure); 7] = [
        ("flat variables", |s| s.flat_variables),
        ("reduced unknowns", |s| s.reduced_unknowns),
        ("expression pool hash-map insertions", |s| s.pool_insertions),
        ("expression pool nodes kept", |s| s.pool_nodes),
        ("expression pool lookups", |s| s.pool_lookups),
        ("tape operations", |s| s.tape),
        ("peak bytes", |s| s.peak_bytes),
    ];
    for (what, f) in checks {
        let (a, b) = per_equation(f);
        eprintln!("{what} per flat equation: {a:.3} at N = 1,000, {b:.3} at N = 10,000");
        assert!(b <= 1.25 * a && b >= 0.5 * a, "{what} per flat equation: {a:.3} at N = 1,000, {b:.3} at N = 10,000");
    }
    // The reduced system of a chain is two unknowns per mass (its states).
    assert_eq!(large.reduced_unknowns, 20_000.0);
}

/// A streamed run's memory does not grow with its output: Example 1 with
/// 1,001 and with 100,001 output points of every variable, each row taken
/// out as it comes (as `vibc run` writes CSV), peaks within 64 KiB of
/// each other, where keeping the rows costs 100,000 × 20 values more; and
/// the rows streamed are the rows a run keeps, to the bit.
#[test]
fn a_streamed_run_does_not_grow_with_its_output() {
    let c = crate::Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let mut simulator = c.simulator();
    let mut peak_of = |interval: f64| {
        let mut exp = c.experiment();
        exp.interval = interval;
        let mut rows = 0usize;
        let mut last = Vec::new();
        let base = start_peak();
        let mut take = |r: &mut crate::Results| {
            let n = r.times.len().saturating_sub(1);
            r.drain_front(n, &mut |_, row| {
                rows += 1;
                last.clear();
                last.extend_from_slice(row);
            });
        };
        let kept = simulator.run_streaming(&exp, &mut |_| {}, Some(&mut take)).expect("runs");
        let peak = peak_since(base);
        (peak, rows + kept.times.len(), last)
    };
    let (small, small_rows, _) = peak_of(0.01);
    let (large, large_rows, streamed) = peak_of(1e-4);
    assert_eq!((small_rows, large_rows), (1_001, 100_001));
    assert!(large - small < 65_536.0, "peak {small} B with 1,001 rows, {large} B with 100,001");
    let mut exp = c.experiment();
    exp.interval = 1e-4;
    let whole = simulator.run(&exp, &mut |_| {}).expect("runs");
    let before_last = whole.row(whole.times.len() - 2);
    assert_eq!(
        streamed.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        before_last.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
}

/// `run_once` (what `vibc run` does) drops the compiled model before it
/// integrates: while the chain (N = 2,000) integrates, the bytes in use
/// are fewer than the flat model's alone (which, kept, would be under
/// them), and a few kilobytes per IDA unknown
/// — and the run is the run a `Simulator` makes, to the bit. (The bytes
/// counted are Rust's: SUNDIALS allocates its vectors with `malloc`, the
/// same in both.)
#[test]
fn a_single_run_integrates_without_the_compiled_model() {
    let compiled = mass_chain(2_000);
    let mut exp = crate::Experiment::of(&compiled);
    exp.stop = 0.05;
    exp.interval = 0.01;
    exp.variables = Some(vec!["m[1].s".into()]);
    let reduce = |model: &vib_compiler::FlatModel| vib_compiler::reduce_model(model, &mut Vec::new()).expect("reduces");
    let whole = crate::Simulator::new(&compiled, reduce(&compiled)).run(&exp, &mut |_| {}).expect("runs");
    let base = start_peak();
    // Made on this thread (the compiler's thread made `compiled`), so that
    // its bytes and their freeing are counted here.
    let model = compiled.clone();
    let model_bytes = (CURRENT.with(|c| c.get()) - base) as f64;
    let sys = reduce(&model);
    let unknowns = (sys.states.len() + sys.algebraic.len()) as f64;
    let mut during = Vec::new();
    let once =
        crate::run_once(model, sys, &exp, &mut |_| during.push(CURRENT.with(|c| c.get()) - base), None).expect("runs");
    let peak = peak_since(base);
    let integrating = *during.iter().max().expect("output points") as f64;
    eprintln!(
        "run_once, N = 2,000: peak {:.1} MB, {:.0} B per unknown while integrating",
        peak / 1e6,
        integrating / unknowns
    );
    assert!(
        integrating < model_bytes,
        "{integrating} B in use while integrating, the flat model {model_bytes} B (the peak {peak} B)"
    );
    let bits = |r: &crate::Results| r.rows().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!((once.times.len(), bits(&once)), (whole.times.len(), bits(&whole)));
}

/// A simulator started once (`start_once`, what `run_once` and so `vibc
/// run` use) drops its initialization plan once the start is solved,
/// before the integration's tape is made: on the chain (N = 2,000) the
/// start then peaks at under half of what a simulator kept for more runs
/// peaks at, above what the lowered model holds — and the run is the
/// same, to the bit.
#[test]
fn a_simulator_started_once_drops_its_initialization_before_the_integration_tape() {
    let compiled = mass_chain(2_000);
    let model = compiled.clone();
    let mut exp = crate::Experiment::of(&model);
    exp.stop = 0.05;
    exp.interval = 0.01;
    exp.variables = Some(vec!["m[1].s".into()]);
    let reduce = || vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    // The peak of starting, above the bytes the simulator holds once made.
    let starting = |start: &mut dyn FnMut() -> crate::Session| {
        let base = start_peak();
        let session = start();
        (peak_since(base), session)
    };
    let mut kept = crate::Simulator::new(&model, reduce());
    let (peak_kept, session) = starting(&mut || kept.start(&exp).expect("starts"));
    let from_kept = session.run_to_end(&exp, &mut |_| {}, None).expect("runs");
    drop(kept);
    let mut once = Some(crate::Simulator::new(&model, reduce()));
    let (peak_once, session) = starting(&mut || once.take().expect("made").start_once(&exp).expect("starts"));
    let from_once = session.run_to_end(&exp, &mut |_| {}, None).expect("runs");
    eprintln!(
        "start, N = 2,000: peak {:.1} MB kept for more runs, {:.1} MB started once",
        peak_kept / 1e6,
        peak_once / 1e6
    );
    assert!(peak_once < 0.5 * peak_kept, "{peak_once} B started once, {peak_kept} B kept");
    let bits = |r: &crate::Results| r.rows().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!((from_once.times.len(), bits(&from_once)), (from_kept.times.len(), bits(&from_kept)));
}

/// `reduce_model_dropping_equations` (what `vibc run` reduces with) frees
/// the flat equations before the reduction's memory peaks: the chain (N =
/// 2,000) peaks lower, by nearly all the equations' bytes, than when the
/// equations stay alive through the reduction — and the reduced system is
/// the same, to the byte of its serialized form.
#[test]
fn the_flat_equations_are_freed_before_the_reduction_peaks() {
    let compiled = mass_chain(2_000);
    // Each copy made on this thread, so that its bytes and their freeing
    // are counted here.
    let kept = compiled.clone();
    let mut dropping = compiled.clone();
    // The bytes the equations hold: those a copy of them allocates.
    let at = CURRENT.with(|c| c.get());
    let copy = kept.equations.clone();
    let equation_bytes = (CURRENT.with(|c| c.get()) - at) as f64;
    drop(copy);
    let base = start_peak();
    let with_equations = vib_compiler::reduce_model(&kept, &mut Vec::new()).expect("reduces");
    let peak_kept = peak_since(base);
    let base = start_peak();
    let without = vib_compiler::reduce_model_dropping_equations(&mut dropping, &mut Vec::new()).expect("reduces");
    let peak_dropping = peak_since(base);
    eprintln!(
        "reduction of N = 2,000: peak {:.1} MB with the flat equations alive, {:.1} MB dropping them ({:.1} MB)",
        peak_kept / 1e6,
        peak_dropping / 1e6,
        equation_bytes / 1e6
    );
    assert!(dropping.equations.is_empty() && !kept.equations.is_empty());
    assert!(
        peak_dropping <= peak_kept - 0.9 * equation_bytes,
        "peak {peak_dropping} B dropping the equations, {peak_kept} B keeping them ({equation_bytes} B)"
    );
    let json = |s: &vib_compiler::ReducedSystem| serde_json::to_string(s).expect("serializes");
    assert_eq!(json(&without), json(&with_equations));
}

/// Issue 20's aim for `vibc flatten --stage reduced`: at most a kilobyte
/// per flat equation at the memory peak. The 10,000-mass chain (140,006
/// flat equations), compiled and reduced as that command does (the flat
/// equations dropped before the reduction's peak), peaks at under 1,024
/// bytes per flat equation in the front end and in the reduction (on top
/// of the flat model it reads). On 2026-12-25 it was 1,389 B (the front
/// end's peak, with every node's path and attribute modifiers alive) before
/// the ninth steps of the issue; the reduction is the peak now.
#[test]
fn flattening_to_the_reduced_system_peaks_within_a_kibibyte_per_flat_equation() {
    let (front_end, model_bytes, reduction, flat_equations) = counted_with_the_compiler(|| {
        let base = start_peak();
        let mut model = mass_chain(10_000);
        let front_end = peak_since(base);
        let model_bytes = (CURRENT.with(|c| c.get()) - base) as f64;
        let flat_equations = model.equations.len();
        let at = start_peak();
        let sys = vib_compiler::reduce_model_dropping_equations(&mut model, &mut Vec::new()).expect("reduces");
        assert_eq!(sys.states.len(), 20_000);
        (front_end, model_bytes, model_bytes + peak_since(at), flat_equations as f64)
    });
    eprintln!(
        "N = 10,000 peaks per flat equation: the front end {:.0} B, the reduction {:.0} B (with the flat model, {:.1} MB)",
        front_end / flat_equations,
        reduction / flat_equations,
        model_bytes / 1e6
    );
    assert_eq!(flat_equations, 140_006.0);
    assert!(model_bytes > 0.0, "the flat model's bytes are counted on this thread");
    for (stage, peak) in [("the front end", front_end), ("the reduction", reduction)] {
        assert!(peak < 1024.0 * flat_equations, "{stage} peaks at {:.0} B per flat equation", peak / flat_equations);
    }
}
