//! Function classes to the function IR (`crate::function`): names in the
//! body resolved to local slots, callees to table entries, package
//! constants to their values.
//!
//! In: a `function` class the evaluator was asked to call (the class table
//! for its bases and callees, the evaluator for constants). Out: its
//! [`FnId`] in the evaluator's [`FunctionTable`], built once (a function
//! that failed to build is reported once and `Silent` after). Must not:
//! run the function, or read the instance tree (a function sees only its
//! arguments and constants).
//!
//! A function is entered in the table with its locals before its body is
//! built, so a recursive call finds it.

use super::classes::{Builtin, ClassId, ClassRef, BUILTIN_ENUMERATIONS};
use super::eval::{Ctx, EvalError, Evaluator};
use crate::diagnostic::{did_you_mean, Diagnostic, Span};
use crate::function::*;
use crate::syntax::ast::*;
use crate::value::{EnumValue, Value};

type R<T> = Result<T, EvalError>;

/// The built-in functions and operators a function body may call (the
/// interpreter's `builtin`), besides those of `builtins::SIGNATURES`.
const FUNCTION_BUILTINS: &[&str] = &[
    "readTable",
    "size",
    "ndims",
    "sum",
    "product",
    "min",
    "max",
    "fill",
    "zeros",
    "ones",
    "identity",
    "diagonal",
    "linspace",
    "transpose",
    "cross",
    "skew",
    "outerProduct",
    "symmetric",
    "scalar",
    "vector",
    "matrix",
    "cat",
    "String",
    "Integer",
    "div",
    "rem",
    "noEvent",
    "homotopy",
    "smooth",
    "semiLinear",
    "integer",
];

/// What a call names.
pub enum Callee {
    /// A built-in function (or a function class declared `external
    /// "builtin"`), by its built-in name.
    Builtin(&'static str),
    /// A function class.
    User(ClassId),
}

/// What `func` names, seen from class `lexical`: a built-in, a function
/// class, or an error (E0213: no function of that name; E0213 too for a
/// class that is not a function).
pub fn resolve_callee(cx: Ctx<'_, '_>, lexical: Option<ClassId>, func: &Name) -> Result<Callee, Diagnostic> {
    let dotted = func.dotted();
    if let Some(sig) = crate::builtins::lookup(&dotted) {
        return Ok(Callee::Builtin(sig.name));
    }
    if let Some(b) = FUNCTION_BUILTINS.iter().find(|b| **b == dotted) {
        return Ok(Callee::Builtin(b));
    }
    let Some(ClassRef::Class(c)) = cx.classes.find_name(lexical, func) else {
        return Err(crate::builtins::unknown_function(func));
    };
    let def = cx.classes.def(c);
    if super::extends_external_object(def).is_some() {
        // `ExternalCombiTimeTable(...)`: the external object's constructor.
        if let Some(ctor) = cx.classes.member_class(c, "constructor") {
            return Ok(Callee::User(ctor));
        }
    }
    if !matches!(def.kind, ClassKind::Function | ClassKind::OperatorFunction | ClassKind::Record) {
        return Err(Diagnostic::error(
            "E0213",
            format!("`{}` is a {}, not a function", cx.classes.full_name(c), def.kind.keyword()),
        )
        .at(func.span, "called here")
        .also(def.name.span, "defined here"));
    }
    let external = def.body.composition().and_then(|comp| comp.external.as_ref());
    if let Some(x) = external.filter(|x| x.language.as_deref() == Some("builtin")) {
        let name = x.call.as_ref().map_or(def.name.name.as_str(), |call| call.function.name.as_str());
        if let Some(sig) = crate::builtins::lookup(name) {
            return Ok(Callee::Builtin(sig.name));
        }
        if let Some(b) = FUNCTION_BUILTINS.iter().find(|b| **b == name) {
            return Ok(Callee::Builtin(b));
        }
    }
    Ok(Callee::User(c))
}

impl Evaluator {
    /// The table entry of function class `class`, built on first use.
    pub fn function(&mut self, cx: Ctx<'_, '_>, class: ClassId) -> R<FnId> {
        if let Some(&id) = self.fn_ids.get(&class) {
            return Ok(id);
        }
        if self.fn_failed.contains(&class) {
            return Err(EvalError::Silent);
        }
        match self.build_function(cx, class) {
            Ok(id) => Ok(id),
            Err(e) => {
                self.fn_ids.remove(&class);
                self.fn_failed.insert(class);
                Err(e)
            }
        }
    }

    fn build_function(&mut self, cx: Ctx<'_, '_>, class: ClassId) -> R<FnId> {
        let def = cx.classes.def(class);
        let name = cx.classes.full_name(class).to_string();
        let mut comps = Vec::new();
        let mut algorithms = Vec::new();
        parts(cx, class, &mut comps, &mut algorithms, 0)?;
        // A record class is called as its constructor (specification
        // 12.6): its components are the inputs, the record the output.
        let record = def.kind == ClassKind::Record;
        let id = FnId(self.functions.functions.len() as u32);
        // Phase 1: the signature, entered before the body is built.
        let mut locals = Vec::with_capacity(comps.len() + 1);
        let (mut inputs, mut outputs) = (Vec::new(), Vec::new());
        for (k, (c, lexical)) in comps.iter().enumerate() {
            let kind = match c.prefixes.causality {
                _ if record => LocalKind::Input,
                Causality::Input => LocalKind::Input,
                Causality::Output => LocalKind::Output,
                Causality::None => LocalKind::Protected,
            };
            match kind {
                LocalKind::Input => inputs.push(k as u32),
                LocalKind::Output => outputs.push(k as u32),
                _ => {}
            }
            let ty = scalar_type(self, cx, *lexical, c)?;
            locals.push(Local {
                name: c.name.name.clone(),
                kind,
                ty,
                dims: Vec::new(),
                default: None,
                span: c.name.span,
            });
        }
        if record {
            outputs.push(locals.len() as u32);
            locals.push(Local {
                name: "(record)".into(),
                kind: LocalKind::Output,
                ty: ScalarType::Record(id),
                dims: Vec::new(),
                default: None,
                span: def.name.span,
            });
        }
        // Nested record types were entered first: this one's id is the next.
        let id = FnId(self.functions.functions.len() as u32);
        if record {
            let out = locals.len() - 1;
            locals[out].ty = ScalarType::Record(id);
        }
        self.functions.functions.push(Function {
            name: name.clone(),
            locals,
            inputs,
            outputs,
            body: Vec::new(),
            span: def.name.span,
            derivative: None,
            generated: None,
            no_derivative: Vec::new(),
            record,
            external: None,
            numeric_of: None,
        });
        self.fn_ids.insert(class, id);
        // Phase 2: sizes, bindings and the body.
        let mut b = Builder { ev: self, cx, id, names: Vec::new(), lexical: class };
        for (k, (c, _)) in comps.iter().enumerate() {
            b.names.push((c.name.name.clone(), k as u32));
        }
        for (k, (c, lexical)) in comps.iter().enumerate() {
            b.lexical = *lexical;
            let mut dims = Vec::new();
            let from_type = b.cx.classes.type_dims(*lexical, &c.type_name);
            for s in c.subscripts.iter().chain(c.type_subscripts.iter()).chain(from_type) {
                dims.push(match s {
                    Subscript::Colon(_) => Dim::Colon,
                    Subscript::Expr(e) => Dim::Size(b.expr(e)?),
                });
            }
            let default = match c.modification.as_ref() {
                Some(m) => {
                    if let Some(arg) = m.args.first() {
                        if m.args.iter().any(|a| {
                            !matches!(
                                a.name.dotted().as_str(),
                                "min"
                                    | "max"
                                    | "unit"
                                    | "displayUnit"
                                    | "quantity"
                                    | "start"
                                    | "nominal"
                                    | "fixed"
                                    | "stateSelect"
                            )
                        }) {
                            return Err(Diagnostic::error(
                                "E0310",
                                "modifiers of a function's locals other than attributes are not supported yet",
                            )
                            .at(arg.span, "modifier")
                            .into());
                        }
                    }
                    m.binding.as_ref().map(|e| b.expr(e)).transpose()?
                }
                None => None,
            };
            let local = &mut b.ev.functions.functions[id.0 as usize].locals[k];
            local.dims = dims;
            local.default = default;
        }
        let mut body = Vec::new();
        if record {
            let f = b.ev.functions.get(id);
            let fields = f.inputs.iter().map(|&s| FnExpr::Local(s)).collect();
            let place = Place { slot: f.outputs[0], subscripts: Vec::new(), fields: Vec::new(), span: def.name.span };
            let value = FnExpr::Record { ty: id, fields, span: def.name.span };
            body.push(Stmt::Assign { place, value, span: def.name.span });
        }
        for alg in &algorithms {
            b.lexical = alg.1;
            for s in &alg.0.statements {
                b.stmt(s, &mut body)?;
            }
        }
        let external = match def.body.composition().and_then(|comp| comp.external.as_ref()) {
            Some(x) if x.language.as_deref() != Some("builtin") => Some(b.external(def, x)?),
            _ => None,
        };
        self.functions.functions[id.0 as usize].body = body;
        self.functions.functions[id.0 as usize].external = external;
        self.derivative_annotation(cx, class, id)?;
        Ok(id)
    }

    /// `annotation(derivative(noDerivative = u) = f_der)`: the derivative
    /// function the library gives, checked against the inputs it must take.
    fn derivative_annotation(&mut self, cx: Ctx<'_, '_>, class: ClassId, id: FnId) -> R<()> {
        let Some(comp) = cx.classes.def(class).body.composition() else { return Ok(()) };
        let Some(arg) = comp.annotations.iter().flat_map(|a| &a.args).find(|a| a.name.dotted() == "derivative") else {
            return Ok(());
        };
        let Some(m) = &arg.modification else { return Ok(()) };
        let Some(Expr { kind: ExprKind::Ref(target), span }) = &m.binding else { return Ok(()) };
        let mut no_derivative = Vec::new();
        for a in &m.args {
            if matches!(a.name.dotted().as_str(), "noDerivative" | "zeroDerivative") {
                if let Some(Expr { kind: ExprKind::Ref(r), .. }) =
                    a.modification.as_ref().and_then(|m| m.binding.as_ref())
                {
                    no_derivative.push(r.parts[0].ident.name.clone());
                }
            }
        }
        let name =
            Name { parts: target.parts.iter().map(|p| p.ident.clone()).collect(), span: *span, global: target.global };
        let Some(ClassRef::Class(dclass)) = cx.classes.find_name(Some(class), &name) else {
            return Err(Diagnostic::error("E0201", format!("unknown derivative function `{}`", name.dotted()))
                .at(*span, "named by `annotation(derivative = ...)`")
                .into());
        };
        self.functions.functions[id.0 as usize].no_derivative = no_derivative;
        let order = m.args.iter().any(|a| a.name.dotted() == "order");
        let d = self.function(cx, dclass)?;
        self.functions.functions[id.0 as usize].derivative = Some(d);
        if order {
            // `derivative(order = 2) = f_der2` on a first derivative
            // `f_der(x, der_x)`: `der(x)` is `der_x`, already an input, so
            // only the last inputs (the derivatives) are differentiated
            // again, as many as `f_der2` takes more than `f_der`.
            let extra = self.functions.get(d).inputs.len().saturating_sub(self.functions.get(id).inputs.len());
            let f = &self.functions.functions[id.0 as usize];
            let with: Vec<usize> =
                f.derivative_inputs(true).iter().enumerate().filter(|(_, w)| **w).map(|(k, _)| k).collect();
            let skip: Vec<String> = with
                .iter()
                .take(with.len().saturating_sub(extra))
                .map(|&k| f.locals[f.inputs[k] as usize].name.clone())
                .collect();
            self.functions.functions[id.0 as usize].no_derivative.extend(skip);
        }
        let f = self.functions.get(id);
        let want = f.inputs.len() + f.derivative_inputs(true).iter().filter(|x| **x).count();
        let (have, want_out) = (
            self.functions.get(d).inputs.len(),
            f.outputs.iter().filter(|&&o| f.locals[o as usize].ty.has_derivative()).count(),
        );
        if have != want || self.functions.get(d).outputs.len() != want_out {
            let message = format!(
                "the derivative `{}` of `{}` takes {have} input(s) and gives {} output(s); {want} and {want_out} are needed",
                self.functions.get(d).name,
                f.name,
                self.functions.get(d).outputs.len()
            );
            self.functions.functions[id.0 as usize].derivative = None;
            return Err(Diagnostic::error("E0306", message).at(*span, "derivative function").into());
        }
        Ok(())
    }
}

/// The components and algorithm sections of function class `class`, its
/// bases' first, each with the class that declares it.
fn parts<'a>(
    cx: Ctx<'_, 'a>,
    class: ClassId,
    comps: &mut Vec<(&'a Component, ClassId)>,
    algorithms: &mut Vec<(&'a Algorithm, ClassId)>,
    depth: usize,
) -> R<()> {
    let def = cx.classes.def(class);
    let comp = match &def.body {
        ClassBody::Long(comp) => comp,
        _ => {
            return Err(Diagnostic::error(
                "E0310",
                format!(
                    "the function `{}` is a short class definition, which is not supported yet",
                    cx.classes.full_name(class)
                ),
            )
            .at(def.name.span, "defined here")
            .into())
        }
    };
    if depth > 32 {
        return Err(Diagnostic::error("E0205", "cyclic `extends` of functions").at(def.name.span, "here").into());
    }
    for el in &comp.elements {
        match el {
            Element::Extends(x) => {
                if x.modification.as_ref().is_some_and(|m| !m.args.is_empty() || m.binding.is_some()) {
                    return Err(Diagnostic::error(
                        "E0310",
                        "modifiers on `extends` in a function are not supported yet",
                    )
                    .at(x.span, "extends with a modifier")
                    .into());
                }
                match cx.classes.find_name(Some(class), &x.base) {
                    Some(ClassRef::Class(base)) => parts(cx, base, comps, algorithms, depth + 1)?,
                    _ => {
                        return Err(Diagnostic::error("E0201", format!("unknown class `{}`", x.base.dotted()))
                            .at(x.base.span, "base class of a function")
                            .into())
                    }
                }
            }
            Element::Component(c) => {
                if let Some(i) = comps.iter().position(|(d, _)| d.name.name == c.name.name) {
                    comps.remove(i);
                }
                comps.push((c, class));
            }
            Element::Class(_) | Element::Import(_) => {}
        }
    }
    for a in &comp.algorithms {
        algorithms.push((a, class));
    }
    if let Some(eq) = comp.equations.first() {
        return Err(Diagnostic::error("E0306", "a function cannot have equations")
            .at(eq.span, "equation in a function")
            .hint("write the body as an `algorithm` section of assignments `:=`")
            .into());
    }
    Ok(())
}

fn scalar_type(ev: &mut Evaluator, cx: Ctx<'_, '_>, lexical: ClassId, c: &Component) -> R<ScalarType> {
    match cx.classes.builtin_type(lexical, &c.type_name) {
        Some(Builtin::Real) => return Ok(ScalarType::Real),
        Some(Builtin::Integer) => return Ok(ScalarType::Integer),
        Some(Builtin::Boolean) => return Ok(ScalarType::Boolean),
        Some(Builtin::String) => return Ok(ScalarType::String),
        Some(Builtin::Enumeration) => return Ok(ScalarType::Enumeration),
        None => {}
    }
    if let Some(ClassRef::Class(t)) = cx.classes.find_name(Some(lexical), &c.type_name) {
        if cx.classes.enumeration(t).is_some() {
            return Ok(ScalarType::Enumeration);
        }
        let def = cx.classes.def(t);
        if def.kind == ClassKind::Record {
            return Ok(ScalarType::Record(ev.function(cx, t)?));
        }
        if super::extends_external_object(def).is_some() {
            // The handle of an external object (an Integer, as instances
            // have it), a pointer in C.
            return Ok(ScalarType::Object);
        }
        return Err(Diagnostic::error(
            "E0310",
            format!(
                "{} `{}` as the type of a function's {} is not supported yet",
                def.kind.keyword(),
                cx.classes.full_name(t),
                c.name.name
            ),
        )
        .at(c.type_name.span, "type of a function input, output or local")
        .into());
    }
    Err(Diagnostic::error("E0201", format!("unknown class `{}`", c.type_name.dotted()))
        .at(c.type_name.span, "type of a function local")
        .into())
}

struct Builder<'e, 't, 'a> {
    ev: &'e mut Evaluator,
    cx: Ctx<'t, 'a>,
    id: FnId,
    /// Names in scope: the function's locals, then `for` variables
    /// (innermost last).
    names: Vec<(String, u32)>,
    /// The class the statement or binding being built was written in.
    lexical: ClassId,
}

impl Builder<'_, '_, '_> {
    /// The interface of an `external "C"` function (specification §12.9):
    /// its explicit call, or the default one (the inputs in order, each
    /// array followed by its sizes as `size_t`; a single scalar output is
    /// the return value, other outputs follow the inputs by address), and
    /// the annotations that say where the C code is.
    fn external(&mut self, def: &ClassDef, x: &crate::syntax::ast::External) -> R<crate::function::External> {
        // An interface vibc cannot call yet leaves the function callable
        // at compile time as an opaque call (`vibc check` counts the
        // model); a call at run time fails with the reason.
        let (c_name, args, returns, unsupported) = match self.external_interface(def, x) {
            Ok((c, a, r)) => (c, a, r, None),
            Err(EvalError::Diag(d)) if d.code == "E0310" => (String::new(), Vec::new(), None, Some(d.message)),
            Err(e) => return Err(e),
        };
        let mut annotations: Vec<&ModArg> = x.annotation.iter().flat_map(|m| &m.args).collect();
        if let Some(comp) = def.body.composition() {
            annotations.extend(comp.annotations.iter().flat_map(|a| &a.args));
        }
        let strings = |key: &str| -> Vec<String> {
            let Some(a) = annotations.iter().find(|a| a.name.dotted() == key) else { return Vec::new() };
            match a.modification.as_ref().and_then(|m| m.binding.as_ref()).map(|e| &e.kind) {
                Some(ExprKind::String(s)) => vec![s.clone()],
                Some(ExprKind::Array(items)) => items
                    .iter()
                    .filter_map(|i| match &i.kind {
                        ExprKind::String(s) => Some(s.clone()),
                        _ => None,
                    })
                    .collect(),
                _ => Vec::new(),
            }
        };
        let file = self.cx.classes.source_name(def.name.span.file);
        let top = crate::library::top_package_dir(std::path::Path::new(&file));
        let directory = |key: &str, default: &str| -> Option<String> {
            let given = strings(key).into_iter().next();
            let uri =
                given.unwrap_or_else(|| format!("modelica://{}/{default}", top.as_ref().map_or("", |t| t.1.as_str())));
            resolve_uri(&uri, top.as_ref().map(|t| t.0.as_path()), std::path::Path::new(&file))
        };
        Ok(crate::function::External {
            c_name,
            args,
            returns,
            unsupported,
            includes: strings("Include"),
            libraries: strings("Library"),
            // A function in a file of its own (not a package): the
            // file's directory.
            include_directory: directory("IncludeDirectory", "Resources/Include").or_else(|| {
                let dir = std::fs::canonicalize(&file).ok()?.parent()?.to_path_buf();
                (top.is_none() && dir.is_dir()).then(|| dir.to_string_lossy().into_owned())
            }),
            library_directory: directory("LibraryDirectory", "Resources/Library"),
        })
    }

    /// The C name, the C arguments and the returned local of an external
    /// function; E0310 for what vibc cannot call yet (another language, a
    /// record argument, an output of unknown size, an argument expression
    /// other than a local, `size` or a literal).
    #[allow(clippy::type_complexity)]
    fn external_interface(
        &mut self,
        def: &ClassDef,
        x: &crate::syntax::ast::External,
    ) -> R<(String, Vec<ExternalArg>, Option<u32>)> {
        if let Some(language) = x.language.as_deref().filter(|l| !matches!(*l, "C" | "builtin")) {
            return Err(Diagnostic::error(
                "E0310",
                format!("external functions in language \"{language}\" are not supported yet"),
            )
            .at(x.span, "external clause")
            .hint("vibc calls C code: `external \"C\"`")
            .into());
        }
        let f = self.ev.functions.get(self.id).clone();
        for &s in f.inputs.iter().chain(&f.outputs) {
            let l = &f.locals[s as usize];
            if let ScalarType::Record(_) = l.ty {
                return Err(Diagnostic::error(
                    "E0310",
                    format!("a record (`{}`) as an argument of an external C function is not supported yet", l.name),
                )
                .at(l.span, "record argument")
                .into());
            }
        }
        for &s in &f.outputs {
            let l = &f.locals[s as usize];
            if l.dims.iter().any(|d| matches!(d, Dim::Colon)) {
                return Err(Diagnostic::error(
                    "E0310",
                    format!("the output `{}` of an external C function needs its sizes (not `:`)", l.name),
                )
                .at(l.span, "output of unknown size")
                .hint("C code writes into a buffer of the declared size: declare it from the inputs, `y[size(x, 1)]`")
                .into());
            }
        }
        Ok(match &x.call {
            Some(call) => {
                let returns = match &call.output {
                    Some(r) => Some(self.external_local(&f, r)?),
                    None => None,
                };
                let mut args = Vec::with_capacity(call.args.len());
                for a in &call.args {
                    args.push(self.external_arg(&f, a)?);
                }
                (call.function.name.clone(), args, returns)
            }
            None => {
                let single = f.outputs.len() == 1 && f.locals[f.outputs[0] as usize].dims.is_empty();
                let returns = single.then(|| f.outputs[0]);
                let mut args = Vec::new();
                let passed = f.inputs.iter().chain(if single { &[][..] } else { &f.outputs[..] });
                for &s in passed {
                    args.push(ExternalArg::Local(s));
                    for dim in 0..f.locals[s as usize].dims.len() {
                        args.push(ExternalArg::Size { slot: s, dim });
                    }
                }
                (def.name.name.clone(), args, returns)
            }
        })
    }

    /// The local a name in an external call refers to.
    fn external_local(&mut self, f: &Function, r: &ComponentRef) -> R<u32> {
        let name = &r.parts[0].ident.name;
        let slot = (r.parts.len() == 1 && r.parts[0].subscripts.is_empty())
            .then(|| f.locals.iter().position(|l| &l.name == name && l.kind != LocalKind::Loop))
            .flatten();
        slot.map(|s| s as u32).ok_or_else(|| {
            Diagnostic::error("E0310", format!("`{name}` in an external call is not supported yet"))
                .at(r.span, "an external call passes the function's own inputs and outputs")
                .into()
        })
    }

    fn external_arg(&mut self, f: &Function, a: &Expr) -> R<ExternalArg> {
        if let ExprKind::Ref(r) = &a.kind {
            if r.parts.len() == 1 && f.locals.iter().any(|l| l.name == r.parts[0].ident.name) {
                return Ok(ExternalArg::Local(self.external_local(f, r)?));
            }
        }
        let ty = match &a.kind {
            ExprKind::Number { integer: true, .. } => ScalarType::Integer,
            ExprKind::Number { .. } => ScalarType::Real,
            ExprKind::String(_) => ScalarType::String,
            ExprKind::Bool(_) => ScalarType::Boolean,
            ExprKind::Call { func, .. } if func.dotted() == "size" => ScalarType::Integer,
            _ => {
                return Err(Diagnostic::error("E0310", "this argument of an external call is not supported yet")
                    .at(a.span, "argument")
                    .hint("pass an input or output of the function, `size(x, k)` or a literal")
                    .into())
            }
        };
        Ok(ExternalArg::Value { expr: self.expr(a)?, ty })
    }

    fn func(&self) -> &Function {
        self.ev.functions.get(self.id)
    }

    fn slot(&self, name: &str) -> Option<u32> {
        self.names.iter().rev().find(|(n, _)| n == name).map(|(_, s)| *s)
    }

    /// The type of field `name` of a value of type `ty` (a record).
    fn field_type(&self, ty: ScalarType, name: &Ident, cref: &ComponentRef) -> R<ScalarType> {
        let ScalarType::Record(rid) = ty else {
            return Err(Diagnostic::error(
                "E0306",
                format!("`{}` has no fields: it is {}, not a record", names_of(cref), crate::arith::article(ty.name())),
            )
            .at(name.span, "field of a value that is not a record")
            .into());
        };
        let table = &self.ev.functions;
        if let Some(l) = table.record_fields(rid).find(|l| l.name == name.name) {
            return Ok(l.ty);
        }
        let mut d =
            Diagnostic::error("E0202", format!("the record `{}` has no field `{}`", table.get(rid).name, name.name))
                .at(name.span, "unknown field");
        if let Some(b) = did_you_mean(&name.name, table.record_fields(rid).map(|l| l.name.as_str())) {
            d = d.hint(format!("did you mean `{b}`?"));
        }
        Err(d.into())
    }

    /// A new local for a `for` variable or comprehension index.
    fn loop_local(&mut self, name: &Ident) -> u32 {
        let f = &mut self.ev.functions.functions[self.id.0 as usize];
        let slot = f.locals.len() as u32;
        f.locals.push(Local {
            name: name.name.clone(),
            kind: LocalKind::Loop,
            ty: ScalarType::Integer,
            dims: Vec::new(),
            default: None,
            span: name.span,
        });
        slot
    }

    fn subscripts(&mut self, subs: &[Subscript]) -> R<Vec<FnSub>> {
        subs.iter()
            .map(|s| match s {
                Subscript::Colon(_) => Ok(FnSub::All),
                Subscript::Expr(e) => Ok(FnSub::Index(self.expr(e)?)),
            })
            .collect()
    }

    fn expr(&mut self, e: &Expr) -> R<FnExpr> {
        Ok(match &e.kind {
            ExprKind::Number { value, integer } => {
                if *integer && *value <= i64::MAX as f64 {
                    FnExpr::Const(Value::Int(*value as i64))
                } else {
                    FnExpr::Const(Value::Real(*value))
                }
            }
            ExprKind::String(s) => FnExpr::Const(Value::Str(s.clone())),
            ExprKind::Bool(b) => FnExpr::Const(Value::Bool(*b)),
            ExprKind::Ref(cref) => self.reference(cref)?,
            ExprKind::Unary { op, operand } => {
                FnExpr::Unary { op: *op, operand: Box::new(self.expr(operand)?), span: e.span }
            }
            ExprKind::Binary { op, lhs, rhs } => {
                FnExpr::Binary { op: *op, lhs: Box::new(self.expr(lhs)?), rhs: Box::new(self.expr(rhs)?), span: e.span }
            }
            ExprKind::If { branches, otherwise } => {
                let mut bs = Vec::with_capacity(branches.len());
                for (c, v) in branches {
                    bs.push((self.expr(c)?, self.expr(v)?));
                }
                FnExpr::If { branches: bs, otherwise: Box::new(self.expr(otherwise)?), span: e.span }
            }
            ExprKind::Array(items) => FnExpr::Array(items.iter().map(|x| self.expr(x)).collect::<R<Vec<_>>>()?),
            ExprKind::Matrix(rows) => FnExpr::Matrix(
                rows.iter().map(|r| r.iter().map(|x| self.expr(x)).collect::<R<Vec<_>>>()).collect::<R<Vec<_>>>()?,
                e.span,
            ),
            ExprKind::Range { start, step, stop } => FnExpr::Range {
                start: Box::new(self.expr(start)?),
                step: step.as_ref().map(|s| self.expr(s).map(Box::new)).transpose()?,
                stop: Box::new(self.expr(stop)?),
                span: e.span,
            },
            ExprKind::Comprehension { body, indices } => self.comprehension(body, indices, e.span)?,
            ExprKind::End => FnExpr::End(e.span),
            ExprKind::Index { base, subscripts } => FnExpr::Index {
                base: Box::new(self.expr(base)?),
                subscripts: self.subscripts(subscripts)?,
                span: e.span,
            },
            ExprKind::Call { func, args, named } => self.call(e, func, args, named, 0)?,
            ExprKind::Tuple(_) => {
                return Err(Diagnostic::error("E0306", "a parenthesized list is not a value")
                    .at(e.span, "tuple")
                    .hint("`(a, b) := f(x)` assigns several outputs")
                    .into())
            }
            ExprKind::FunctionPartial { .. } | ExprKind::Break => {
                return Err(super::unsupported::expression(e).map_or(EvalError::Silent, EvalError::Diag))
            }
        })
    }

    fn comprehension(&mut self, body: &Expr, indices: &[(Ident, Option<Expr>)], span: Span) -> R<FnExpr> {
        let Some(((name, range), rest)) = indices.split_first() else {
            return self.expr(body);
        };
        let Some(range) = range else {
            return Err(Diagnostic::error("E0310", "an index without a range (`for i`) is not supported yet")
                .at(name.span, "give the range: `for i in 1:n`")
                .into());
        };
        let range = self.expr(range)?;
        let slot = self.loop_local(name);
        self.names.push((name.name.clone(), slot));
        let inner = self.comprehension(body, rest, span);
        self.names.pop();
        Ok(FnExpr::Comprehension { body: Box::new(inner?), slot, range: Box::new(range), span })
    }

    fn reference(&mut self, cref: &ComponentRef) -> R<FnExpr> {
        let first = &cref.parts[0];
        if !cref.global {
            if let Some(slot) = self.slot(&first.ident.name) {
                let mut base = FnExpr::Local(slot);
                if !first.subscripts.is_empty() {
                    base = FnExpr::Index {
                        base: Box::new(base),
                        subscripts: self.subscripts(&first.subscripts)?,
                        span: cref.span,
                    };
                }
                let mut ty = self.func().locals[slot as usize].ty;
                for part in &cref.parts[1..] {
                    ty = self.field_type(ty, &part.ident, cref)?;
                    base = FnExpr::Field { base: Box::new(base), name: part.ident.name.clone(), span: cref.span };
                    if !part.subscripts.is_empty() {
                        base = FnExpr::Index {
                            base: Box::new(base),
                            subscripts: self.subscripts(&part.subscripts)?,
                            span: cref.span,
                        };
                    }
                }
                return Ok(base);
            }
        }
        let names: Vec<&str> = cref.parts.iter().map(|p| p.ident.name.as_str()).collect();
        let (last, init) = cref.parts.split_last().expect("a reference has a part");
        if init.iter().any(|p| !p.subscripts.is_empty()) {
            return Err(Diagnostic::error("E0310", "subscripted package names are not supported")
                .at(cref.span, "here")
                .into());
        }
        if let ["pi"] = names.as_slice() {
            return Ok(FnExpr::Const(Value::Real(std::f64::consts::PI)));
        }
        if let [ty, lit] = names.as_slice() {
            if let Some((_, literals)) = BUILTIN_ENUMERATIONS.iter().find(|(n, _)| n == ty) {
                if let Some(i) = literals.iter().position(|l| l == lit) {
                    return Ok(FnExpr::Const(Value::Enum(EnumValue {
                        ty: ty.to_string(),
                        literal: lit.to_string(),
                        index: i as i64 + 1,
                    })));
                }
            }
        }
        let value =
            if cref.global { None } else { self.ev.constant_in(self.cx, Some(self.lexical), &names, cref.span)? };
        let Some(value) = value else {
            let f = self.func();
            let mut d =
                Diagnostic::error("E0202", format!("unknown name `{}` in the function `{}`", names.join("."), f.name))
                    .at(cref.span, "not an input, output, local or constant");
            if let Some(b) = did_you_mean(&first.ident.name, f.locals.iter().map(|l| l.name.as_str())) {
                d = d.hint(format!("did you mean `{b}`?"));
            }
            return Err(d.into());
        };
        let base = FnExpr::Const(value);
        if last.subscripts.is_empty() {
            return Ok(base);
        }
        Ok(FnExpr::Index { base: Box::new(base), subscripts: self.subscripts(&last.subscripts)?, span: cref.span })
    }

    /// A call in a function body; `output` selects the value of a call
    /// with several outputs.
    fn call(&mut self, e: &Expr, func: &Name, args: &[Expr], named: &[(Ident, Expr)], output: usize) -> R<FnExpr> {
        let dotted = func.dotted();
        if matches!(
            dotted.as_str(),
            "der"
                | "initial"
                | "terminal"
                | "cardinality"
                | "getInstanceName"
                | "pre"
                | "edge"
                | "change"
                | "sample"
                | "reinit"
                | "assert"
                | "terminate"
        ) {
            return Err(Diagnostic::error("E0306", format!("`{dotted}(...)` cannot be used in a function expression"))
                .at(e.span, "not allowed here")
                .into());
        }
        match resolve_callee(self.cx, Some(self.lexical), func)? {
            Callee::Builtin(name) => {
                if let Some((id, _)) = named.first() {
                    return Err(Diagnostic::error(
                        "E0310",
                        format!("named arguments of the built-in `{name}` are not supported yet"),
                    )
                    .at(id.span, "named argument")
                    .into());
                }
                let args = args.iter().map(|a| self.expr(a)).collect::<R<Vec<_>>>()?;
                Ok(FnExpr::Builtin { name: name.to_string(), args, span: e.span })
            }
            Callee::User(c) => {
                let callee = self.ev.function(self.cx, c)?;
                let args = self.bind(callee, func, args, named, e.span)?;
                Ok(FnExpr::Call { func: callee, args, output, span: e.span })
            }
        }
    }

    /// Positional and named arguments placed on the callee's inputs.
    fn bind(
        &mut self,
        callee: FnId,
        func: &Name,
        args: &[Expr],
        named: &[(Ident, Expr)],
        span: Span,
    ) -> R<Vec<Option<FnExpr>>> {
        let built: Vec<FnExpr> = args.iter().map(|a| self.expr(a)).collect::<R<_>>()?;
        let mut named_built = Vec::with_capacity(named.len());
        for (id, x) in named {
            named_built.push((id, self.expr(x)?));
        }
        place_arguments(self.ev.functions.get(callee), func, built, named_built, span)
    }

    fn place(&mut self, cref: &ComponentRef) -> R<Place> {
        let first = &cref.parts[0];
        let Some(slot) = self.slot(&first.ident.name).filter(|_| !cref.global) else {
            return Err(Diagnostic::error(
                "E0202",
                format!("`{}` is not a local of the function `{}`", names_of(cref), self.func().name),
            )
            .at(cref.span, "cannot be assigned")
            .into());
        };
        let mut fields = Vec::with_capacity(cref.parts.len() - 1);
        let mut ty = self.func().locals[slot as usize].ty;
        for part in &cref.parts[1..] {
            ty = self.field_type(ty, &part.ident, cref)?;
            fields.push((part.ident.name.clone(), self.subscripts(&part.subscripts)?));
        }
        let local = &self.func().locals[slot as usize];
        if matches!(local.kind, LocalKind::Input | LocalKind::Loop) {
            let what = if local.kind == LocalKind::Input { "an input" } else { "a `for` variable" };
            return Err(Diagnostic::error(
                "E0306",
                format!("`{}` is {what} of `{}` and cannot be assigned", local.name, self.func().name),
            )
            .at(cref.span, "assigned here")
            .also(local.span, "declared here")
            .hint("assign a protected local or an output instead")
            .into());
        }
        Ok(Place { slot, subscripts: self.subscripts(&first.subscripts)?, fields, span: cref.span })
    }

    fn stmt(&mut self, s: &Statement, out: &mut Vec<Stmt>) -> R<()> {
        match &s.kind {
            StatementKind::Assign { lhs, rhs } => {
                let place = self.place(lhs)?;
                let value = self.expr(rhs)?;
                out.push(Stmt::Assign { place, value, span: s.span });
            }
            StatementKind::TupleAssign { outputs, call } => {
                let ExprKind::Call { func, args, named } = &call.kind else {
                    return Err(Diagnostic::error("E0306", "`(a, b) := ...` needs a function call on the right")
                        .at(call.span, "not a call")
                        .into());
                };
                let Callee::User(c) = resolve_callee(self.cx, Some(self.lexical), func)? else {
                    return Err(Diagnostic::error("E0306", format!("`{}` has one output", func.dotted()))
                        .at(call.span, "a built-in function")
                        .into());
                };
                let callee = self.ev.function(self.cx, c)?;
                let n_out = self.ev.functions.get(callee).outputs.len();
                if outputs.len() > n_out {
                    return Err(Diagnostic::error(
                        "E0306",
                        format!("`{}` has {n_out} output(s), {} are assigned", func.dotted(), outputs.len()),
                    )
                    .at(s.span, "too many outputs")
                    .into());
                }
                let mut places = Vec::with_capacity(outputs.len());
                for o in outputs {
                    places.push(match o {
                        None => None,
                        Some(Expr { kind: ExprKind::Ref(cref), .. }) => Some(self.place(cref)?),
                        Some(other) => {
                            return Err(Diagnostic::error("E0306", "an output must be assigned to a variable")
                                .at(other.span, "not a variable")
                                .into())
                        }
                    });
                }
                let args = self.bind(callee, func, args, named, call.span)?;
                out.push(Stmt::AssignOutputs { places, func: callee, args, span: s.span });
            }
            StatementKind::Call(e) => out.push(self.call_statement(e, s.span)?),
            StatementKind::If { branches, otherwise } => {
                let mut bs = Vec::with_capacity(branches.len());
                for (c, body) in branches {
                    let c = self.expr(c)?;
                    let mut b = Vec::new();
                    for st in body {
                        self.stmt(st, &mut b)?;
                    }
                    bs.push((c, b));
                }
                let mut other = Vec::new();
                for st in otherwise {
                    self.stmt(st, &mut other)?;
                }
                out.push(Stmt::If { branches: bs, otherwise: other });
            }
            StatementKind::For { indices, body } => out.push(self.for_loop(indices, body, s.span)?),
            StatementKind::While { condition, body } => {
                let condition = self.expr(condition)?;
                let mut b = Vec::new();
                for st in body {
                    self.stmt(st, &mut b)?;
                }
                out.push(Stmt::While { condition, body: b, span: s.span });
            }
            StatementKind::When { .. } => {
                return Err(Diagnostic::error("E0306", "a function cannot contain `when` statements")
                    .at(s.span, "when statement")
                    .into())
            }
            StatementKind::Break => out.push(Stmt::Break),
            StatementKind::Return => out.push(Stmt::Return),
        }
        Ok(())
    }

    fn for_loop(&mut self, indices: &[(Ident, Option<Expr>)], body: &[Statement], span: Span) -> R<Stmt> {
        let Some(((name, range), rest)) = indices.split_first() else {
            return Err(Diagnostic::error("E0306", "a `for` loop needs an index").at(span, "here").into());
        };
        let Some(range) = range else {
            return Err(Diagnostic::error("E0310", "a `for` loop needs a range: `for i in 1:n loop`")
                .at(name.span, "no range")
                .into());
        };
        let range = self.expr(range)?;
        let slot = self.loop_local(name);
        self.names.push((name.name.clone(), slot));
        let r = (|| -> R<Vec<Stmt>> {
            let mut b = Vec::new();
            if rest.is_empty() {
                for st in body {
                    self.stmt(st, &mut b)?;
                }
            } else {
                b.push(self.for_loop(rest, body, span)?);
            }
            Ok(b)
        })();
        self.names.pop();
        Ok(Stmt::For { slot, range, body: r?, span })
    }

    fn call_statement(&mut self, e: &Expr, span: Span) -> R<Stmt> {
        let ExprKind::Call { func, args, named } = &e.kind else {
            return Err(Diagnostic::error("E0306", "a statement must be an assignment or a call")
                .at(span, "here")
                .into());
        };
        if func.dotted() == "assert" {
            let bound = crate::builtins::bind_arguments(func, args, named, e.span)?;
            let condition = self.expr(crate::builtins::required(&bound, 0, func, e.span)?)?;
            let message = self.expr(crate::builtins::required(&bound, 1, func, e.span)?)?;
            let warning = match bound.get(2).copied().flatten() {
                None => false,
                Some(level) => match self.expr(level)? {
                    FnExpr::Const(Value::Enum(lit)) => lit.literal == "warning",
                    _ => {
                        return Err(Diagnostic::error(
                            "E0306",
                            "the level of an `assert` must be an `AssertionLevel` literal",
                        )
                        .at(level.span, "not a literal")
                        .into())
                    }
                },
            };
            return Ok(Stmt::Assert { condition, message, warning, span });
        }
        if let Ok(Callee::User(c)) = resolve_callee(self.cx, Some(self.lexical), func) {
            if reports_an_error(self.cx, c) {
                // `Modelica.Utilities.Streams.error(message)`, external
                // `ModelicaError`: the call fails with its message.
                let message = match (args.first(), named.first()) {
                    (Some(m), _) | (None, Some((_, m))) => self.expr(m)?,
                    (None, None) => FnExpr::Const(Value::Str(String::new())),
                };
                return Ok(Stmt::Assert {
                    condition: FnExpr::Const(Value::Bool(false)),
                    message,
                    warning: false,
                    span,
                });
            }
        }
        if func.dotted() == "terminate" {
            return Err(Diagnostic::error("E0310", "`terminate` in a function is not supported yet")
                .at(e.span, "terminate")
                .into());
        }
        Ok(Stmt::Call(self.call(e, func, args, named, 0)?))
    }
}

/// A directory an annotation names: `modelica://Top.Sub/path` (in the
/// package tree of `top`, or beside it), `file:///path`, an absolute path,
/// or a path relative to the file's directory. `None` when it does not
/// exist.
fn resolve_uri(uri: &str, top: Option<&std::path::Path>, file: &std::path::Path) -> Option<String> {
    let path = if let Some(rest) = uri.strip_prefix("modelica://") {
        let (class, sub) = rest.split_once('/').unwrap_or((rest, ""));
        let mut names = class.split('.');
        let first = names.next()?;
        let root = top?;
        let base = if root.file_name().is_some_and(|n| crate::library::unversioned(&n.to_string_lossy()).0 == first) {
            root.to_path_buf()
        } else {
            root.parent()?.join(first)
        };
        names.fold(base, |p, n| p.join(n)).join(sub)
    } else if let Some(rest) = uri.strip_prefix("file://") {
        std::path::PathBuf::from(rest)
    } else {
        let p = std::path::PathBuf::from(uri);
        if p.is_absolute() {
            p
        } else {
            file.parent()?.join(p)
        }
    };
    path.is_dir().then(|| path.canonicalize().unwrap_or(path).to_string_lossy().into_owned())
}

/// Is `class` an external function that calls `ModelicaError` (MSL's
/// `Modelica.Utilities.Streams.error`), which vibc runs as a failing
/// `assert`?
fn reports_an_error(cx: Ctx<'_, '_>, class: ClassId) -> bool {
    let def = cx.classes.def(class);
    def.body
        .composition()
        .and_then(|c| c.external.as_ref())
        .and_then(|x| x.call.as_ref())
        .is_some_and(|call| call.function.name == "ModelicaError")
}

/// Places the arguments of a call of `f`: positional first, then named;
/// `None` for an input left to its default.
pub fn place_arguments<T>(
    f: &Function,
    func: &Name,
    args: Vec<T>,
    named: Vec<(&Ident, T)>,
    span: Span,
) -> R<Vec<Option<T>>> {
    if args.len() > f.inputs.len() {
        return Err(Diagnostic::error(
            "E0306",
            format!("`{}` takes {} argument(s), but {} were given", f.name, f.inputs.len(), args.len()),
        )
        .at(span, "too many arguments")
        .also(f.span, "defined here")
        .into());
    }
    let mut out: Vec<Option<T>> = Vec::with_capacity(f.inputs.len());
    out.extend(args.into_iter().map(Some));
    out.resize_with(f.inputs.len(), || None);
    for (id, x) in named {
        let Some(i) = f.input_position(&id.name) else {
            let inputs: Vec<&str> = f.inputs.iter().map(|&s| f.locals[s as usize].name.as_str()).collect();
            let mut d = Diagnostic::error("E0306", format!("`{}` has no input `{}`", f.name, id.name))
                .at(id.span, "unknown argument")
                .note(format!("its inputs: {}", inputs.join(", ")));
            if let Some(b) = did_you_mean(&id.name, inputs.iter().copied()) {
                d = d.hint(format!("did you mean `{b}`?"));
            }
            return Err(d.into());
        };
        if out[i].is_some() {
            return Err(Diagnostic::error("E0306", format!("argument `{}` of `{}` is given twice", id.name, f.name))
                .at(id.span, "given again")
                .into());
        }
        out[i] = Some(x);
    }
    for (k, (slot, a)) in f.inputs.iter().zip(&out).enumerate() {
        // Defaults are built before any body that could call `f`, so an
        // input without one is known to need an argument.
        let local = &f.locals[*slot as usize];
        if a.is_none() && local.default.is_none() {
            return Err(Diagnostic::error(
                "E0306",
                format!("`{}` needs its argument `{}` (input {})", f.name, local.name, k + 1),
            )
            .at(span, "missing argument")
            .also(local.span, "declared without a default")
            .hint(format!("pass it: `{}(..., {} = ...)`", func.dotted(), local.name))
            .into());
        }
    }
    Ok(out)
}

fn names_of(cref: &ComponentRef) -> String {
    cref.parts.iter().map(|p| p.ident.name.as_str()).collect::<Vec<_>>().join(".")
}

/// A function named through a component, `world.gravityAcceleration(r)`
/// (specification 5.3.2): the function class the component's class (as
/// redeclared for it) declares under that name, and the modifiers of the
/// short class definitions on the way (`function gravityAcceleration =
/// standardGravityAcceleration(g = g, mu = mu)`), which give inputs
/// their values from the component's parameters.
pub struct MemberFunction<'a> {
    pub class: ClassId,
    /// Input name, value, and the instance the value is evaluated in; the
    /// outer modifier first.
    pub defaults: Vec<(&'a Ident, &'a Expr, super::InstId)>,
}

/// The function `func` names through a component of `scope`, if its
/// first part is one.
pub fn member_function<'a>(
    ev: &Evaluator,
    cx: Ctx<'_, 'a>,
    func: &Name,
    scope: super::InstId,
) -> Option<MemberFunction<'a>> {
    let (last, path) = func.parts.split_last()?;
    if path.is_empty() || func.global {
        return None;
    }
    let mut node = super::child_by_name(cx.nodes, scope, &path[0].name)?;
    for p in &path[1..] {
        node = super::child_by_name(cx.nodes, node, &p.name)?;
    }
    let super::InstKind::Model { class, .. } = cx.nodes[node.0 as usize].kind else { return None };
    let member = cx.classes.member_class(class, &last.name)?;
    let (mut c, mut at) = ev.redeclared.resolve(cx.nodes, node, member);
    let mut defaults: Vec<(&'a Ident, &'a Expr, super::InstId)> = Vec::new();
    for _ in 0..32 {
        let def = cx.classes.def(c);
        let ClassBody::Short(s) = &def.body else { break };
        for arg in s.modification.iter().flat_map(|m| &m.args) {
            let (Some(binding), [name]) =
                (arg.modification.as_ref().and_then(|m| m.binding.as_ref()), arg.name.parts.as_slice())
            else {
                continue;
            };
            if !defaults.iter().any(|(n, _, _)| n.name == name.name) {
                defaults.push((name, binding, at));
            }
        }
        let Some(ClassRef::Class(next)) = cx.classes.find_name(cx.classes.get(c).parent, &s.base) else { return None };
        (c, at) = ev.redeclared.resolve(cx.nodes, at, next);
    }
    let def = cx.classes.def(c);
    matches!(def.kind, ClassKind::Function | ClassKind::OperatorFunction)
        .then_some(MemberFunction { class: c, defaults })
}
