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

// ------------------------------------------------- Modelica 3.6 constructs

/// Parses a file that must have no diagnostics.
fn parse_ok(src: &str) -> StoredDefinition {
    let mut diags = Vec::new();
    let def = parse(FileId(0), src, &mut diags);
    assert!(diags.is_empty(), "{src}: unexpected errors {diags:?}");
    def
}

/// The composition of the first class of `src`.
fn comp_of(def: &StoredDefinition) -> &Composition {
    def.classes[0].body.composition().expect("a long class")
}

fn components(c: &Composition) -> Vec<&Component> {
    c.elements
        .iter()
        .filter_map(|e| match e {
            Element::Component(c) => Some(c),
            _ => None,
        })
        .collect()
}

fn nested<'d>(c: &'d Composition, name: &str) -> &'d ClassDef {
    c.elements
        .iter()
        .find_map(|e| match e {
            Element::Class(k) if k.name.name == name => Some(k),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no class {name}"))
}

fn text(src: &str, s: crate::diagnostic::Span) -> &str {
    &src[s.start as usize..s.end as usize]
}

#[test]
fn modelica_expressions() {
    let cases = [
        ("[1, 2; 3, 4]", "[1 2; 3 4]"),
        ("[a]", "[a]"),
        ("{2*i for i in 1:n}", "(for (* 2 i) i in (: 1 n))"),
        ("{a[i] + b[j] for i in 1:2, j}", "(for (+ a[i] b[j]) i in (: 1 2), j)"),
        ("sum(x[i] for i in 1:n)", "(sum (for x[i] i in (: 1 n)))"),
        ("x[end]", "x[end]"),
        ("x[end - 1, 2:end]", "x[(- end 1),(: 2 end)]"),
        ("der(x + y)", "(der (+ x y))"),
        ("initial() and not terminal()", "(and (initial ) (not (terminal )))"),
        ("pure(f(x))", "(pure (f x))"),
        ("f(function g(a = 1, b = h), 2)", "(f (function g a=1 b=h) 2)"),
        ("f(k = function g())", "(f k=(function g ))"),
        (".A.b + .f(1)", "(+ .A.b (.f 1))"),
        ("rev. axis . phi", "rev.axis.phi"),
        ("'x y' + 'x' + x", "(+ (+ 'x y' 'x') x)"),
        ("'a\\'b\"'", "'a\\'b\"'"),
        ("\"a\" + \"b\"", "(+ \"a\" \"b\")"),
        ("(f(x))[2]", "(index (f x) 2)"),
        ("sample(0, 0.1) or Clock(0.1) == c", "(or (sample 0 0.1) (== (Clock 0.1) c))"),
        ("a.b[1].f", "a.b[1].f"),
        ("x[:, 1]", "x[:,1]"),
        ("if end > 1 then a[end] else 0", "(if (> end 1) a[end] else 0)"),
    ];
    for (src, expect) in cases {
        check_expr(src, expect);
    }
}

#[test]
fn quoted_identifiers_keep_their_quotes() {
    let def = parse_ok("model 'M 1' Real 'x'; Real x; end 'M 1';");
    assert_eq!(def.classes[0].name.name, "'M 1'");
    let names: Vec<String> = components(comp_of(&def)).iter().map(|c| c.name.name.clone()).collect();
    assert_eq!(names, ["'x'", "x"]);
}

#[test]
fn class_prefixes_and_kinds() {
    let src = "package P
      encapsulated model A end A;
      partial block B end B;
      function F end F;
      pure function G end G;
      impure function H end H;
      operator record R end R;
      operator O end O;
      operator function OF end OF;
      pure operator function POF end POF;
      expandable connector Bus end Bus;
      record Rec end Rec;
      class C end C;
    end P;";
    let def = parse_ok(src);
    let c = comp_of(&def);
    let kinds: Vec<(String, ClassKind, Purity, bool, bool)> = c
        .elements
        .iter()
        .filter_map(|e| match e {
            Element::Class(k) => Some((k.name.name.clone(), k.kind, k.purity, k.encapsulated, k.partial)),
            _ => None,
        })
        .collect();
    use ClassKind::*;
    use Purity::*;
    let want = [
        ("A", Model, Unspecified, true, false),
        ("B", Block, Unspecified, false, true),
        ("F", Function, Unspecified, false, false),
        ("G", Function, Pure, false, false),
        ("H", Function, Impure, false, false),
        ("R", OperatorRecord, Unspecified, false, false),
        ("O", Operator, Unspecified, false, false),
        ("OF", OperatorFunction, Unspecified, false, false),
        ("POF", OperatorFunction, Pure, false, false),
        ("Bus", ExpandableConnector, Unspecified, false, false),
        ("Rec", Record, Unspecified, false, false),
        ("C", Class, Unspecified, false, false),
    ];
    let got: Vec<(&str, ClassKind, Purity, bool, bool)> =
        kinds.iter().map(|(n, k, p, e, pa)| (n.as_str(), *k, *p, *e, *pa)).collect();
    assert_eq!(got, want);
    assert_eq!(OperatorRecord.keyword(), "operator record");
}

#[test]
fn functions_with_algorithms_and_external_clauses() {
    let src = r#"package P
  function f "doc"
    input Real x;
    input Real v[:];
    output Real y;
    output Real z = 2;
  protected
    Integer i;
  algorithm
    y := x;
    (y, , z) := g(x, v);
    (, z) := g(x);
    print("x");
    if x > 0 then y := 1; elseif x < 0 then y := -1; else y := 0; end if;
    for k in 1:3, j in 1:2 loop y := y + k*j; end for;
    while y > 10 loop y := y / 2; if y < 1 then break; end if; end while;
    when initial() then z := 1; elsewhen x > 1 then z := 2; end when;
    return;
  initial algorithm
    z := 0;
    annotation(Inline = true);
  end f;
  function e
    input Real x;
    output Real y;
  external "C" y = ext_e(x, size(x, 1)) annotation(Library = "m");
    annotation(Documentation(info = "<html></html>"));
  end e;
  function b
    input Real x;
    output Real y;
  external "builtin";
  end b;
  function n
  external;
  end n;
  function c
    input Real x;
  external ext_c(x);
  end c;
end P;"#;
    let def = parse_ok(src);
    let p = comp_of(&def);
    let f = nested(p, "f");
    assert_eq!(f.kind, ClassKind::Function);
    let fc = f.body.composition().expect("long");
    assert_eq!(components(fc).len(), 5);
    assert_eq!(fc.algorithms.len(), 1);
    assert_eq!(fc.initial_algorithms.len(), 1);
    assert_eq!(fc.annotations.len(), 1, "annotation after the algorithm section");
    let a = &fc.algorithms[0];
    assert!(text(src, a.span).starts_with("algorithm"));
    let kinds: Vec<&str> = a
        .statements
        .iter()
        .map(|s| match &s.kind {
            StatementKind::Assign { .. } => "assign",
            StatementKind::Call(_) => "call",
            StatementKind::TupleAssign { .. } => "tuple",
            StatementKind::If { .. } => "if",
            StatementKind::For { .. } => "for",
            StatementKind::While { .. } => "while",
            StatementKind::When { .. } => "when",
            StatementKind::Break => "break",
            StatementKind::Return => "return",
        })
        .collect();
    assert_eq!(kinds, ["assign", "tuple", "tuple", "call", "if", "for", "while", "when", "return"]);
    let StatementKind::TupleAssign { outputs, call } = &a.statements[1].kind else { panic!() };
    assert_eq!(outputs.iter().map(|o| o.is_some()).collect::<Vec<_>>(), [true, false, true]);
    assert_eq!(sexpr(call), "(g x v)");
    let StatementKind::TupleAssign { outputs, .. } = &a.statements[2].kind else { panic!() };
    assert_eq!(outputs.iter().map(|o| o.is_some()).collect::<Vec<_>>(), [false, true]);
    let StatementKind::If { branches, otherwise } = &a.statements[4].kind else { panic!() };
    assert_eq!((branches.len(), otherwise.len()), (2, 1));
    let StatementKind::For { indices, body } = &a.statements[5].kind else { panic!() };
    assert_eq!((indices.len(), body.len()), (2, 1));
    let StatementKind::While { condition, body } = &a.statements[6].kind else { panic!() };
    assert_eq!(sexpr(condition), "(> y 10)");
    let StatementKind::If { branches, .. } = &body[1].kind else { panic!() };
    assert!(matches!(branches[0].1[0].kind, StatementKind::Break));
    let StatementKind::When { branches } = &a.statements[7].kind else { panic!() };
    assert_eq!(branches.len(), 2);
    assert!(text(src, a.statements[3].span).starts_with("print(\"x\")"));

    let e = nested(p, "e").body.composition().expect("long");
    let ext = e.external.as_ref().expect("external");
    assert_eq!(ext.language.as_deref(), Some("C"));
    let call = ext.call.as_ref().expect("call");
    assert_eq!(call.function.name, "ext_e");
    assert_eq!(call.output.as_ref().map(|o| o.parts[0].ident.name.as_str()), Some("y"));
    assert_eq!(call.args.len(), 2);
    assert!(ext.annotation.is_some());
    assert_eq!(e.annotations.len(), 1, "class annotation after `external`");
    assert!(text(src, ext.span).starts_with("external \"C\""));
    let b = nested(p, "b").body.composition().expect("long").external.as_ref().expect("external");
    assert_eq!((b.language.as_deref(), b.call.is_none()), (Some("builtin"), true));
    let n = nested(p, "n").body.composition().expect("long").external.as_ref().expect("external");
    assert_eq!((n.language.is_none(), n.call.is_none()), (true, true));
    let c = nested(p, "c").body.composition().expect("long").external.as_ref().expect("external");
    assert!(c.call.as_ref().is_some_and(|c| c.output.is_none() && c.function.name == "ext_c"));
}

#[test]
fn enumerations_der_classes_and_class_extends() {
    let src = r#"package P
  type E = enumeration(a "first", b, 'c d' "third") "an enumeration";
  type Open = enumeration(:);
  type None_ = enumeration();
  type DF = der(f, x, y);
  redeclare model extends M(k = 2) "more"
    Real z;
  equation
    z = 1;
  end M;
  model extends N end N;
end P;"#;
    let def = parse_ok(src);
    let p = comp_of(&def);
    let e = nested(p, "E");
    let ClassBody::Enumeration { literals, open } = &e.body else { panic!("{:?}", e.body) };
    assert!(!open);
    let lits: Vec<(&str, Option<&str>)> = literals.iter().map(|l| (l.name.name.as_str(), l.doc.as_deref())).collect();
    assert_eq!(lits, [("a", Some("first")), ("b", None), ("'c d'", Some("third"))]);
    assert_eq!(e.doc.as_deref(), Some("an enumeration"));
    assert!(matches!(&nested(p, "Open").body, ClassBody::Enumeration { literals, open: true } if literals.is_empty()));
    assert!(
        matches!(&nested(p, "None_").body, ClassBody::Enumeration { literals, open: false } if literals.is_empty())
    );
    let ClassBody::Der { function, wrt } = &nested(p, "DF").body else { panic!() };
    assert_eq!(function.dotted(), "f");
    assert_eq!(wrt.iter().map(|w| w.name.as_str()).collect::<Vec<_>>(), ["x", "y"]);
    let m = nested(p, "M");
    assert!(m.redeclare);
    let ClassBody::Extends(x) = &m.body else { panic!() };
    assert_eq!(x.modification.as_ref().map(|m| m.args[0].name.dotted()), Some("k".into()));
    assert_eq!((components(&x.composition).len(), x.composition.equations.len()), (1, 1));
    assert_eq!(m.doc.as_deref(), Some("more"));
    assert!(matches!(&nested(p, "N").body, ClassBody::Extends(_)));
    // `class extends` closed by another name is E0105, as for a long class.
    let (_, errs) = check_file("model extends M end N;");
    assert_eq!(errs, ["E0105@1:21"]);
}

#[test]
fn element_prefixes_conditions_and_constraints() {
    let src = r#"model M
  inner Real a;
  outer Real b;
  inner outer Real c;
  replaceable Real d constrainedby Real(min = 0) "constraint doc" annotation(choicesAllMatching = true);
  redeclare replaceable Real e;
  redeclare final Real f2;
  Support support if useSupport "doc" annotation(Dialog(enable = true));
  replaceable package Medium = Modelica.Media.Water constrainedby .Modelica.Media.Interfaces.PartialMedium;
  replaceable model Inner = Base;
  parameter Real g annotation(Evaluate = true);
  stream Real h;
  flow discrete input Real i;
  constant output Real j = 1;
  parameter input Real k = 1;
end M;"#;
    let def = parse_ok(src);
    let c = comp_of(&def);
    let cs = components(c);
    let by = |n: &str| *cs.iter().find(|c| c.name.name == n).unwrap_or_else(|| panic!("no {n}"));
    assert!(by("a").inner && !by("a").outer);
    assert!(!by("b").inner && by("b").outer);
    assert!(by("c").inner && by("c").outer);
    let d = by("d");
    assert!(d.replaceable && !d.redeclare);
    let cc = d.constrainedby.as_ref().expect("constrainedby");
    assert_eq!(cc.base.dotted(), "Real");
    assert!(cc.modification.is_some());
    assert_eq!(cc.doc.as_deref(), Some("constraint doc"));
    assert!(cc.annotation.is_some());
    assert!(by("e").redeclare && by("e").replaceable);
    assert!(by("f2").redeclare && by("f2").is_final);
    let s = by("support");
    assert_eq!(s.condition.as_ref().map(sexpr).as_deref(), Some("useSupport"));
    assert_eq!(text(src, s.condition.as_ref().expect("condition").span), "useSupport");
    assert_eq!(s.doc.as_deref(), Some("doc"));
    assert!(s.annotation.is_some());
    let medium = nested(c, "Medium");
    assert!(medium.replaceable && matches!(medium.body, ClassBody::Short(_)));
    let mc = medium.constrainedby.as_ref().expect("constrainedby");
    assert!(mc.base.global);
    assert_eq!(mc.base.dotted(), "Modelica.Media.Interfaces.PartialMedium");
    assert!(nested(c, "Inner").replaceable);
    let g = by("g").annotation.as_ref().expect("annotation");
    assert_eq!(g.args[0].name.dotted(), "Evaluate");
    assert!(by("h").prefixes.stream);
    let i = by("i").prefixes;
    assert!(i.flow && i.variability == Variability::Discrete && i.causality == Causality::Input);
    let j = by("j").prefixes;
    assert!(j.variability == Variability::Constant && j.causality == Causality::Output);
}

#[test]
fn modifications_with_redeclarations_and_break() {
    let src = r#"model M
  A a(redeclare package Medium = Water, redeclare Real x(start = 1) "x", redeclare each final model B = C(k = 1),
      replaceable model D = E constrainedby F, each final k = 2, final s(start = 0) = 1, redeclare replaceable Real y,
      redeclare function f = g, redeclare type T = enumeration(a, b), v = break);
  extends Base(k = 1, break x, break connect(a.p, b.n)) annotation(IconMap(primitivesVisible = false));
  extends .Other;
end M;"#;
    let def = parse_ok(src);
    let c = comp_of(&def);
    let a = components(c)[0];
    let args = &a.modification.as_ref().expect("modification").args;
    let summary: Vec<(String, bool, bool, bool, bool, &str)> = args
        .iter()
        .map(|g| {
            let what = match g.element.as_deref() {
                Some(ModElement::Class(_)) => "class",
                Some(ModElement::Component(_)) => "component",
                None => "mod",
            };
            (g.name.dotted(), g.redeclare, g.replaceable, g.each, g.is_final, what)
        })
        .collect();
    let s = |n: &str| n.to_string();
    assert_eq!(
        summary,
        [
            (s("Medium"), true, false, false, false, "class"),
            (s("x"), true, false, false, false, "component"),
            (s("B"), true, false, true, true, "class"),
            (s("D"), false, true, false, false, "class"),
            (s("k"), false, false, true, true, "mod"),
            (s("s"), false, false, false, true, "mod"),
            (s("y"), true, true, false, false, "component"),
            (s("f"), true, false, false, false, "class"),
            (s("T"), true, false, false, false, "class"),
            (s("v"), false, false, false, false, "mod"),
        ]
    );
    let Some(ModElement::Class(b)) = args[2].element.as_deref() else { panic!() };
    assert!(matches!(&b.body, ClassBody::Short(sc) if sc.base.dotted() == "C" && sc.modification.is_some()));
    assert!(args[3].constrainedby.as_ref().is_some_and(|c| c.base.dotted() == "F"));
    let Some(ModElement::Component(x)) = args[1].element.as_deref() else { panic!() };
    assert_eq!((x.type_name.dotted(), x.doc.as_deref()), ("Real".into(), Some("x")));
    assert!(matches!(args[7].element.as_deref(), Some(ModElement::Class(f)) if f.kind == ClassKind::Function));
    assert!(
        matches!(args[8].element.as_deref(), Some(ModElement::Class(t)) if matches!(t.body, ClassBody::Enumeration { .. }))
    );
    let binding = args[9].modification.as_ref().and_then(|m| m.binding.as_ref()).expect("binding");
    assert!(matches!(binding.kind, ExprKind::Break));
    let exts: Vec<&Extends> = c
        .elements
        .iter()
        .filter_map(|e| match e {
            Element::Extends(x) => Some(x),
            _ => None,
        })
        .collect();
    let x = exts[0];
    assert_eq!(x.modification.as_ref().map(|m| m.args.len()), Some(1));
    assert_eq!(x.breaks.len(), 2);
    assert!(matches!(&x.breaks[0].kind, BreakKind::Element(id) if id.name == "x"));
    assert!(matches!(&x.breaks[1].kind, BreakKind::Connect(p, n) if p.parts.len() == 2 && n.parts.len() == 2));
    assert_eq!(text(src, x.breaks[1].span), "break connect(a.p, b.n)");
    assert!(x.annotation.is_some());
    assert!(exts[1].base.global && exts[1].base.dotted() == "Other");
}

#[test]
fn equations_when_tuples_and_imports() {
    let src = r#"within;
model M
  import A.B.{c, d};
  import E = A.B;
  import A.*;
  .A.B.T t;
  Real x[3], y;
equation
  when sample(0, 1) then
    y = pre(y) + 1;
    reinit(x[1], 0);
  elsewhen initial() then
    y = 0;
  end when;
  (a, , b) = f(x);
  x[end] = 1;
  connect(a. p /* c */ , b .n // c
  );
  annotation(experiment(StopTime = 1));
end M;"#;
    let def = parse_ok(src);
    assert!(def.within.is_none());
    let c = comp_of(&def);
    let imports: Vec<String> = c
        .elements
        .iter()
        .filter_map(|e| match e {
            Element::Import(i) => Some(match &i.kind {
                ImportKind::Single(n) => format!("single {}", n.dotted()),
                ImportKind::Wildcard(n) => format!("wildcard {}", n.dotted()),
                ImportKind::Alias(a, n) => format!("alias {} {}", a.name, n.dotted()),
            }),
            _ => None,
        })
        .collect();
    assert_eq!(imports, ["single A.B.c", "single A.B.d", "alias E A.B", "wildcard A"]);
    let t = components(c)[0];
    assert!(t.type_name.global);
    assert_eq!(t.type_name.dotted(), "A.B.T");
    // Spans end at the last token, not at the whitespace after it.
    assert_eq!(text(src, t.type_name.span), ".A.B.T");
    let EquationKind::When { branches } = &c.equations[0].kind else { panic!() };
    assert_eq!(branches.len(), 2);
    assert_eq!(sexpr(&branches[0].0), "(sample 0 1)");
    assert_eq!(branches[0].1.len(), 2);
    assert!(matches!(&branches[0].1[1].kind, EquationKind::Call(_)));
    assert!(text(src, c.equations[0].span).starts_with("when sample(0, 1) then"));
    let EquationKind::Simple { lhs, rhs } = &c.equations[1].kind else { panic!() };
    assert_eq!((sexpr(lhs).as_str(), sexpr(rhs).as_str()), ("(tuple a _ b)", "(f x)"));
    let EquationKind::Simple { lhs, .. } = &c.equations[2].kind else { panic!() };
    assert_eq!(sexpr(lhs), "x[end]");
    let EquationKind::Connect { a, b } = &c.equations[3].kind else { panic!() };
    assert_eq!((a.parts.len(), b.parts.len()), (2, 2));
    assert_eq!((text(src, a.span), text(src, b.span)), ("a. p", "b .n"));
    assert_eq!(c.annotations.len(), 1);
}
