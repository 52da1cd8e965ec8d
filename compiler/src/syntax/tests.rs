//! Data-driven parser tests: each case is source text and the expected
//! tree, written as an S-expression so that precedence and associativity
//! are visible at a glance.

use super::ast::*;
use super::parse;
use crate::diagnostic::FileId;

fn sexpr(e: &Expr) -> String {
    match &e.kind {
        ExprKind::Number { value, integer } => {
            if *integer {
                format!("{}", *value as i64)
            } else {
                format!("{value:?}")
            }
        }
        ExprKind::String(s) => format!("{s:?}"),
        ExprKind::Bool(b) => b.to_string(),
        ExprKind::Ref(r) => {
            (if r.global { "." } else { "" }).to_string()
                + &r.parts
                    .iter()
                    .map(|p| {
                        if p.subscripts.is_empty() {
                            p.ident.name.clone()
                        } else {
                            let subs: Vec<String> = p
                                .subscripts
                                .iter()
                                .map(|s| match s {
                                    Subscript::Colon(_) => ":".into(),
                                    Subscript::Expr(e) => sexpr(e),
                                })
                                .collect();
                            format!("{}[{}]", p.ident.name, subs.join(","))
                        }
                    })
                    .collect::<Vec<_>>()
                    .join(".")
        }
        ExprKind::Call { func, args, named } => {
            let mut parts: Vec<String> = args.iter().map(sexpr).collect();
            parts.extend(named.iter().map(|(n, e)| format!("{}={}", n.name, sexpr(e))));
            let dot = if func.global { "." } else { "" };
            format!("({dot}{} {})", func.dotted(), parts.join(" "))
        }
        ExprKind::Unary { op, operand } => {
            let o = match op {
                UnOp::Neg => "neg",
                UnOp::Plus => "pos",
                UnOp::Not => "not",
            };
            format!("({o} {})", sexpr(operand))
        }
        ExprKind::Binary { op, lhs, rhs } => {
            format!("({} {} {})", crate::instantiate::eval::bin_sym(*op), sexpr(lhs), sexpr(rhs))
        }
        ExprKind::If { branches, otherwise } => {
            let b: Vec<String> = branches.iter().map(|(c, v)| format!("{} {}", sexpr(c), sexpr(v))).collect();
            format!("(if {} else {})", b.join(" "), sexpr(otherwise))
        }
        ExprKind::Array(items) => format!("{{{}}}", items.iter().map(sexpr).collect::<Vec<_>>().join(" ")),
        ExprKind::Range { start, step, stop } => match step {
            Some(s) => format!("(: {} {} {})", sexpr(start), sexpr(s), sexpr(stop)),
            None => format!("(: {} {})", sexpr(start), sexpr(stop)),
        },
        ExprKind::Tuple(items) => format!(
            "(tuple {})",
            items.iter().map(|i| i.as_ref().map_or("_".to_string(), sexpr)).collect::<Vec<_>>().join(" ")
        ),
        ExprKind::End => "end".into(),
        ExprKind::Matrix(rows) => format!(
            "[{}]",
            rows.iter().map(|r| r.iter().map(sexpr).collect::<Vec<_>>().join(" ")).collect::<Vec<_>>().join("; ")
        ),
        ExprKind::Comprehension { body, indices } => {
            let ix: Vec<String> = indices
                .iter()
                .map(|(i, r)| match r {
                    Some(r) => format!("{} in {}", i.name, sexpr(r)),
                    None => i.name.clone(),
                })
                .collect();
            format!("(for {} {})", sexpr(body), ix.join(", "))
        }
        ExprKind::FunctionPartial { func, named } => {
            let parts: Vec<String> = named.iter().map(|(n, e)| format!("{}={}", n.name, sexpr(e))).collect();
            format!("(function {} {})", func.dotted(), parts.join(" "))
        }
        ExprKind::Index { base, subscripts } => {
            let subs: Vec<String> = subscripts
                .iter()
                .map(|s| match s {
                    Subscript::Colon(_) => ":".into(),
                    Subscript::Expr(e) => sexpr(e),
                })
                .collect();
            format!("(index {} {})", sexpr(base), subs.join(","))
        }
        ExprKind::Break => "break".into(),
    }
}

/// Parses `model M Real x = <expr>; end M;` and checks the binding's tree.
fn check_expr(expr: &str, expect: &str) {
    let src = format!("model M Real x = {expr}; end M;");
    let mut diags = Vec::new();
    let def = parse(FileId(0), &src, &mut diags);
    assert!(diags.is_empty(), "{expr}: unexpected errors {diags:?}");
    let ClassBody::Long(c) = &def.classes[0].body else { panic!("long class") };
    let Element::Component(comp) = &c.elements[0] else { panic!("component") };
    let binding = comp.modification.as_ref().and_then(|m| m.binding.as_ref()).expect("binding");
    assert_eq!(sexpr(binding), expect, "for `{expr}`");
}

#[test]
fn expressions() {
    let cases = [
        ("1", "1"),
        ("2.5", "2.5"),
        (".5", "0.5"),
        ("1e-3", "0.001"),
        ("1E3", "1000.0"),
        ("3.", "3.0"),
        ("a + b*c", "(+ a (* b c))"),
        ("a - b - c", "(- (- a b) c)"),
        ("a / b / c", "(/ (/ a b) c)"),
        ("-a*b", "(neg (* a b))"),
        ("-a + b", "(+ (neg a) b)"),
        ("-a^2", "(neg (^ a 2))"),
        ("a^b", "(^ a b)"),
        ("2*(a + b)", "(* 2 (+ a b))"),
        ("a < b and c >= d or not e", "(or (and (< a b) (>= c d)) (not e))"),
        ("a == b", "(== a b)"),
        ("a <> b", "(<> a b)"),
        ("if a then 1 elseif b then 2 else 3", "(if a 1 b 2 else 3)"),
        ("1 + (if a then 1 else 2)", "(+ 1 (if a 1 else 2))"),
        ("der(x) + sin(2*pi*t)", "(+ (der x) (sin (* (* 2 pi) t)))"),
        ("atan2(y, x)", "(atan2 y x)"),
        ("m[i + 1].flange_a.s", "m[(+ i 1)].flange_a.s"),
        ("r[1]*r[2]", "(* r[1] r[2])"),
        ("{1, 2, {3}}", "{1 2 {3}}"),
        ("1:N", "(: 1 N)"),
        ("1:2:N", "(: 1 2 N)"),
        ("true and false", "(and true false)"),
        ("\"a\\\"b\"", "\"a\\\"b\""),
        ("Modelica.Math.sin(x)", "(Modelica.Math.sin x)"),
        ("f(x, k = 2)", "(f x k=2)"),
        ("a .* b", "(.* a b)"),
        ("a .+ b ./ c .^ 2", "(+ a (./ b (.^ c 2)))"),
        ("x[:]", "x[:]"),
        ("time", "time"),
        ("endx + inputs", "(+ endx inputs)"),
    ];
    for (src, expect) in cases {
        check_expr(src, expect);
    }
}

/// Parses a whole file; returns (class names, error codes with line:col).
fn check_file(src: &str) -> (Vec<String>, Vec<String>) {
    let mut diags = Vec::new();
    let def = parse(FileId(0), src, &mut diags);
    let file = crate::diagnostic::SourceFile::new("t", src);
    let names = def.classes.iter().map(|c| c.name.name.clone()).collect();
    let errs = diags
        .iter()
        .map(|d| {
            let (l, c) = d.labels.first().map(|l| file.line_col(l.span.start)).unwrap_or((0, 0));
            format!("{}@{l}:{c}", d.code)
        })
        .collect();
    (names, errs)
}

#[test]
fn files() {
    let cases: &[(&str, &[&str], &[&str])] = &[
        ("", &[], &[]),
        ("// nothing\n/* at all */", &[], &[]),
        ("model A end A;", &["A"], &[]),
        ("within; model A end A;", &["A"], &[]),
        ("within P.Q; model A end A;", &["A"], &[]),
        ("model A \"doc\" + \" more\" Real x \"x doc\"; end A;", &["A"], &[]),
        ("package P model A end A; model B end B; end P;", &["P"], &[]),
        ("connector RealInput = input Real \"in\";", &["RealInput"], &[]),
        ("type Length = Real(unit = \"m\", min = 0);", &["Length"], &[]),
        ("partial model A end A; model B extends A(x = 1); end B;", &["A", "B"], &[]),
        ("model A public Real x; protected Real y; public parameter Real z = 1; end A;", &["A"], &[]),
        ("model A import P.Q; import P.*; import X = P.Q.R; end A;", &["A"], &[]),
        ("model A Real a, b(start = 1), c[3] = {1, 2, 3}; end A;", &["A"], &[]),
        ("model A flow Real f; parameter Integer n = 2; constant Real g = 9.81; input Real u; output Real y; discrete Real d; end A;", &["A"], &[]),
        ("model A M m[N](each k = 1, final c = 2, s(start = 0, fixed = true)); end A;", &["A"], &[]),
        (
            "model A equation for i in 1:N loop connect(a[i].b, c[i + 1].d); end for; if n > 1 then x = 1; elseif n > 0 then x = 2; else x = 3; end if; assert(x > 0, \"x\"); end A;",
            &["A"],
            &[],
        ),
        ("model A initial equation x = 1; equation der(x) = -x; end A;", &["A"], &[]),
        ("model A Real x annotation(Dialog(group = \"g\")); annotation(experiment(StopTime = 1), Icon(graphics = {Line(points = {{0, 0}, {1, 1}})})); end A;", &["A"], &[]),
        // Errors, with recovery at the next top-level class.
        ("model A Real x end A;\nmodel B end B;", &["B"], &["E0101@1:16"]),
        ("model A\n  x = 1;\nend A;\nmodel B end B;", &["B"], &["E0101@2:5"]),
        ("model A equation\n  x = = 1;\nend A;\nmodel B end B;", &["B"], &["E0101@2:7"]),
        ("model A equation\n  x = ;\nend A;", &[], &["E0101@2:7"]),
        ("model A equation\n  x;\nend A;", &["A"], &["E0101@2:3"]),
        ("model A end B;", &["A"], &["E0105@1:13"]),
        ("model A /* open", &[], &["E0102@1:9"]),
        ("model A \"open", &[], &["E0103@1:9"]),
        ("model A Real x = 1e999; end A;", &["A"], &["E0106@1:18"]),
        ("model end end;", &[], &["E0101@1:7"]),
        ("model A Real x = (1 + 2; end A;", &[], &["E0101@1:24"]),
        ("model A function f end f; end A;", &["A"], &[]),
        ("model A Real 'x y'; end A;\nmodel B Real x = ; end B;\nmodel C end C;", &["A", "C"], &["E0101@2:18"]),
        ("\u{FEFF}model A end A;", &["A"], &[]),
    ];
    for (src, names, errs) in cases {
        let (n, e) = check_file(src);
        assert_eq!(n, *names, "classes of {src:?}");
        assert_eq!(e, *errs, "errors of {src:?}");
    }
}

#[test]
fn deep_brackets_are_rejected_without_overflow() {
    let depth = 100_000;
    let src = format!("model A Real x = {}1{}; end A;", "(".repeat(depth), ")".repeat(depth));
    let (_, errs) = check_file(&src);
    assert_eq!(errs.len(), 1);
    assert!(errs[0].starts_with("E0104"), "{errs:?}");
}

#[test]
fn nesting_just_below_the_limit_parses() {
    let depth = super::MAX_NESTING - 1;
    let src = format!("model A Real x = {}1{}; end A;", "(".repeat(depth), ")".repeat(depth));
    let (names, errs) = std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(move || check_file(&src))
        .expect("thread")
        .join()
        .expect("no panic");
    assert_eq!(names, ["A"]);
    assert!(errs.is_empty(), "{errs:?}");
}

/// An expression standing alone, as the command line gives one (a sweep's
/// metric): the whole text, spans into it, and a syntax error that points
/// at the token where the parse failed.
#[test]
fn an_expression_standing_alone() {
    let file = crate::diagnostic::FileId(3);
    let mut diags = Vec::new();
    let e = super::parse_expression(file, " max(abs(m[3].s))", &mut diags).expect("parses");
    assert!(diags.is_empty(), "{diags:?}");
    assert_eq!((e.span.file, e.span.start, e.span.end), (file, 1, 17));
    let ExprKind::Call { func, args, .. } = &e.kind else { panic!("a call: {e:?}") };
    assert_eq!(func.dotted(), "max");
    assert!(matches!(&args[0].kind, ExprKind::Call { func, .. } if func.dotted() == "abs"));
    assert!(super::parse_expression(file, "max(x; 2)", &mut diags).is_none());
    assert_eq!(diags.len(), 1);
    assert_eq!((diags[0].code, diags[0].labels[0].span.start), ("E0101", 5));
    diags.clear();
    let deep = format!("{}x{}", "(".repeat(300), ")".repeat(300));
    assert!(super::parse_expression(file, &deep, &mut diags).is_none());
    assert_eq!(diags[0].code, "E0104");
}

// ------------------------------------------------------------------ MSL

/// The root of the Modelica Standard Library: the first `MODELICAPATH`
/// entry that holds a `Modelica` directory, else `<repo>/../shared/msl`.
fn msl_root() -> Option<std::path::PathBuf> {
    if let Ok(path) = std::env::var("MODELICAPATH") {
        for entry in path.split(':').filter(|e| !e.is_empty()) {
            let p = std::path::PathBuf::from(entry);
            if p.join("Modelica").is_dir() {
                return Some(p);
            }
        }
    }
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let p = repo.join("../shared/msl");
    p.join("Modelica").is_dir().then_some(p)
}

fn mo_files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut entries: Vec<_> = entries.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            mo_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "mo") {
            out.push(p);
        }
    }
}

/// Every `.mo` file of the Modelica Standard Library parses without a
/// syntax error. Each file is parsed and dropped, one at a time.
#[test]
fn the_modelica_standard_library_parses() {
    let Some(root) = msl_root() else {
        assert!(std::env::var("CI").as_deref() != Ok("true"), "MSL not found (set MODELICAPATH) and CI=true");
        println!("skipped: MSL not found (set MODELICAPATH)");
        return;
    };
    let mut files = Vec::new();
    mo_files(&root, &mut files);
    assert!(!files.is_empty(), "no .mo files under {}", root.display());
    let start = std::time::Instant::now();
    let mut failures = Vec::new();
    let mut bytes = 0usize;
    for path in &files {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) => {
                failures.push(format!("{}: cannot read: {e}", path.display()));
                continue;
            }
        };
        bytes += text.len();
        let mut diags = Vec::new();
        let def = parse(FileId(0), &text, &mut diags);
        drop(def);
        if let Some(d) = diags.first() {
            let file = crate::diagnostic::SourceFile::new("msl", &text);
            let (l, c) = d.labels.first().map(|l| file.line_col(l.span.start)).unwrap_or((0, 0));
            let label = d.labels.first().map_or("", |l| l.message.as_str());
            failures.push(format!("{}:{l}:{c}: {} {} ({label})", path.display(), d.code, d.message));
        }
    }
    let elapsed = start.elapsed();
    println!(
        "parsed {} MSL files ({:.1} MB) from {} in {:.2} s; {} with errors",
        files.len(),
        bytes as f64 / 1e6,
        root.display(),
        elapsed.as_secs_f64(),
        failures.len()
    );
    assert!(failures.is_empty(), "{} of {} files failed:\n{}", failures.len(), files.len(), failures.join("\n"));
}
