//! Modelica functions as the compiler keeps them once their names are
//! resolved: locals by slot, callees by [`FnId`], package constants folded
//! to values.
//!
//! In: built by `instantiate::functions` from a `function` class (its
//! inputs, outputs, protected locals and `algorithm` section). Out: a
//! [`FunctionTable`], read by the interpreter (`interp`, compile-time calls
//! in parameter bindings, and the place run-time calls will go through)
//! and by `flatten` (inlining of straight-line functions into equations).
//! Must not: look names up (that was done when building) or depend on the
//! instance tree; a function sees only its arguments.

pub mod derivative;
pub mod interp;
pub mod table_file;

use crate::diagnostic::Span;
use crate::syntax::ast::{BinOp, UnOp};
use crate::value::Value;
use serde::{Deserialize, Serialize};

/// A function of the table.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct FnId(pub u32);

/// A run-time call, as the symbolic layer's `Node::FnCall` makes it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CallSite {
    pub func: crate::function::FnId,
    /// The output, and the element of it (indices from 0) when it is an
    /// array.
    pub output: usize,
    pub element: Vec<usize>,
    /// The sizes of each input's argument; `None`: its default.
    pub inputs: Vec<Option<Vec<usize>>>,
}

/// The functions a compilation calls.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FunctionTable {
    pub functions: Vec<Function>,
    /// What calls the C code of `external` functions: the runtime's loaded
    /// library (`vib_runtime::external`), attached before a run. Without
    /// it (at compile time, in `vibc check`) a call of an external
    /// function fails with [`interp::Failure::external`] set.
    #[serde(skip)]
    pub externals: Option<std::sync::Arc<dyn ExternalCalls>>,
}

/// Calls the C functions of a table's `external` functions (implemented
/// by the runtime, which compiles and loads the C code).
pub trait ExternalCalls: Send + Sync + std::fmt::Debug {
    /// Calls the C function of `f` (table entry `id`). `args` holds one
    /// value per C argument of [`External::args`], in order: the inputs'
    /// values, and for outputs the value they start with (its shape is
    /// the buffer's), which the call overwrites; `ret` the value of the
    /// return value's local, overwritten likewise. An `Err` is the C
    /// code's `ModelicaError` message (or why the call could not be made).
    fn call(&self, id: FnId, f: &Function, args: &mut [Value], ret: Option<&mut Value>) -> Result<(), String>;
}

/// An `external "C"` function's interface (specification §12.9): the C
/// function, how the Modelica function's locals map onto its arguments,
/// and where its code is.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct External {
    /// The C function's name.
    pub c_name: String,
    /// The C call's arguments, in order.
    pub args: Vec<ExternalArg>,
    /// The local the C function's return value is assigned to; `None`:
    /// the C function returns `void`.
    pub returns: Option<u32>,
    /// The function's `Include` annotation (C text put before the call).
    #[serde(default)]
    pub includes: Vec<String>,
    /// The `Library` annotation's names.
    #[serde(default)]
    pub libraries: Vec<String>,
    /// The `IncludeDirectory` (C headers and sources), resolved to a path.
    #[serde(default)]
    pub include_directory: Option<String>,
    /// The `LibraryDirectory` (prebuilt libraries), resolved to a path.
    #[serde(default)]
    pub library_directory: Option<String>,
    /// Why vibc cannot call this function yet (another language than C, a
    /// record argument, an output of unknown size): it is an opaque call
    /// when compiling, and a call at run time fails with this.
    #[serde(default)]
    pub unsupported: Option<String>,
}

/// One argument of an external C call.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ExternalArg {
    /// A local: an input scalar by value, an array by the address of its
    /// first element (row-major), an output scalar by address.
    Local(u32),
    /// An expression (`size(x, 1)`, a constant): evaluated, by value, of
    /// scalar type `ty`.
    Value { expr: FnExpr, ty: ScalarType },
    /// The size of dimension `dim` of array local `slot`, as a C `size_t`
    /// (the default call's arguments after an array).
    Size { slot: u32, dim: usize },
}

impl FunctionTable {
    pub fn get(&self, id: FnId) -> &Function {
        &self.functions[id.0 as usize]
    }

    /// The fields of the record type `ty` (its constructor's inputs).
    pub fn record_fields(&self, ty: FnId) -> impl Iterator<Item = &Local> {
        let f = self.get(ty);
        f.inputs.iter().map(move |&s| &f.locals[s as usize])
    }
}

/// One function: its locals (inputs first, in declaration order, then
/// outputs and protected locals, then `for` variables) and its body.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Function {
    /// The full name (`Modelica.Math.Vectors.interpolate`).
    pub name: String,
    pub locals: Vec<Local>,
    /// Slots of the inputs, in the order of positional arguments.
    pub inputs: Vec<u32>,
    /// Slots of the outputs, in the order of `(a, b) := f(x)`.
    pub outputs: Vec<u32>,
    pub body: Vec<Stmt>,
    /// Where the function is defined.
    pub span: Span,
    /// The derivative function `annotation(derivative = f_der)` gives;
    /// index reduction (time derivatives) calls it.
    #[serde(default)]
    pub derivative: Option<FnId>,
    /// The derivative function built from the body (forward mode, by
    /// `derivative::derivative` on first use); Jacobians call it, and index
    /// reduction when there is no annotation.
    #[serde(default)]
    pub generated: Option<FnId>,
    /// Inputs the derivative function takes no derivative of
    /// (`noDerivative`, `zeroDerivative`), by name.
    #[serde(default)]
    pub no_derivative: Vec<String>,
    /// A record constructor: the record class's components are its
    /// inputs (the record's fields, in order) and its one output is the
    /// record.
    #[serde(default)]
    pub record: bool,
    /// An `external "C"` function: the C function it calls. At compile
    /// time a call fails (the value is not known, `EvalError::External`);
    /// at run time the table's [`FunctionTable::externals`] calls it.
    #[serde(default)]
    pub external: Option<External>,
    /// The derivative of an external function without a derivative
    /// annotation (whose body vibc cannot see): the interpreter runs that
    /// function twice, at the inputs moved by ±h along their derivatives,
    /// and takes the central difference.
    #[serde(default)]
    pub numeric_of: Option<FnId>,
}

impl Function {
    /// For each input: does the derivative function take its derivative?
    /// Every Real input for the built derivative; for the annotated one
    /// (`annotated`, when there is one) not the `noDerivative` ones.
    pub fn derivative_inputs(&self, annotated: bool) -> Vec<bool> {
        let annotated = annotated && self.derivative.is_some();
        self.inputs
            .iter()
            .map(|&s| {
                let l = &self.locals[s as usize];
                l.ty.has_derivative() && !(annotated && self.no_derivative.contains(&l.name))
            })
            .collect()
    }
}

impl Function {
    /// The position of the input named `name`.
    pub fn input_position(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|&s| self.locals[s as usize].name == name)
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LocalKind {
    Input,
    Output,
    Protected,
    /// A `for` variable or the index of a comprehension.
    Loop,
}

/// The scalar type of a local (an array local has it for its elements).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScalarType {
    Real,
    Integer,
    Boolean,
    String,
    Enumeration,
    /// A record, by its constructor (whose inputs are its fields).
    Record(FnId),
    /// An external object (a class that `extends ExternalObject`): a
    /// handle (`Value::Int`) that the runtime maps to the C pointer its
    /// constructor returned.
    Object,
}

impl ScalarType {
    /// Does a value of this type have a derivative (a Real, or a record,
    /// whose derivative is the record of its Real fields' derivatives)?
    pub fn has_derivative(self) -> bool {
        matches!(self, ScalarType::Real | ScalarType::Record(_))
    }

    pub fn name(self) -> &'static str {
        match self {
            ScalarType::Real => "Real",
            ScalarType::Integer => "Integer",
            ScalarType::Boolean => "Boolean",
            ScalarType::String => "String",
            ScalarType::Enumeration => "enumeration",
            ScalarType::Record(_) => "record",
            ScalarType::Object => "external object",
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Local {
    pub name: String,
    pub kind: LocalKind,
    pub ty: ScalarType,
    /// Declared dimensions; empty for a scalar.
    pub dims: Vec<Dim>,
    /// The binding (`input Integer iLast = 1`, `Integer n = size(x, 1)`):
    /// an input's default, the initial value of an output or protected
    /// local, evaluated in declaration order when the call starts.
    pub default: Option<FnExpr>,
    pub span: Span,
}

/// One declared dimension of a local.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Dim {
    /// `[:]`: the size of the argument (an input), or of what is assigned.
    Colon,
    Size(FnExpr),
}

/// A function's expression.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum FnExpr {
    Const(Value),
    Local(u32),
    /// The field of a record: `R.T`.
    Field {
        base: Box<FnExpr>,
        name: String,
        span: Span,
    },
    /// A record built from its fields, in the order of its constructor's
    /// inputs (the body of a record constructor).
    Record {
        ty: FnId,
        fields: Vec<FnExpr>,
        span: Span,
    },
    /// `x[i]`, `M[i, j]`, `M[:, 1]`, `(f(x))[2]`.
    Index {
        base: Box<FnExpr>,
        subscripts: Vec<FnSub>,
        span: Span,
    },
    Unary {
        op: UnOp,
        operand: Box<FnExpr>,
        span: Span,
    },
    Binary {
        op: BinOp,
        lhs: Box<FnExpr>,
        rhs: Box<FnExpr>,
        span: Span,
    },
    If {
        branches: Vec<(FnExpr, FnExpr)>,
        otherwise: Box<FnExpr>,
        span: Span,
    },
    /// `{a, b, c}`.
    Array(Vec<FnExpr>),
    /// `[a, b; c, d]`.
    Matrix(Vec<Vec<FnExpr>>, Span),
    Range {
        start: Box<FnExpr>,
        step: Option<Box<FnExpr>>,
        stop: Box<FnExpr>,
        span: Span,
    },
    /// `{body for i in range}` (the index is local `slot`).
    Comprehension {
        body: Box<FnExpr>,
        slot: u32,
        range: Box<FnExpr>,
        span: Span,
    },
    /// `end` in a subscript: the size of the dimension it indexes.
    End(Span),
    /// A built-in function or operator (`sin`, `size`, `min`, `String`…).
    Builtin {
        name: String,
        args: Vec<FnExpr>,
        span: Span,
    },
    /// A call of a function of the table. `args` has one entry per input
    /// of the callee (positional and named arguments already placed);
    /// `None` takes the input's default. The value is output `output`.
    Call {
        func: FnId,
        args: Vec<Option<FnExpr>>,
        output: usize,
        span: Span,
    },
}

impl FnExpr {
    pub fn span(&self) -> Option<Span> {
        match self {
            FnExpr::Const(_) | FnExpr::Local(_) | FnExpr::Array(_) => None,
            FnExpr::Index { span, .. }
            | FnExpr::Unary { span, .. }
            | FnExpr::Binary { span, .. }
            | FnExpr::If { span, .. }
            | FnExpr::Matrix(_, span)
            | FnExpr::Range { span, .. }
            | FnExpr::Comprehension { span, .. }
            | FnExpr::End(span)
            | FnExpr::Builtin { span, .. }
            | FnExpr::Field { span, .. }
            | FnExpr::Record { span, .. }
            | FnExpr::Call { span, .. } => Some(*span),
        }
    }
}

/// A subscript: an index (or an array of indices), or `:` (all).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum FnSub {
    Index(FnExpr),
    All,
}

/// The target of an assignment: a local, or elements of it, or fields of
/// a record local (`r.a[2].b := x`: `fields` is `[(a, [2]), (b, [])]`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Place {
    pub slot: u32,
    pub subscripts: Vec<FnSub>,
    #[serde(default)]
    pub fields: Vec<(String, Vec<FnSub>)>,
    pub span: Span,
}

/// A statement of an `algorithm` section.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Stmt {
    Assign {
        place: Place,
        value: FnExpr,
        span: Span,
    },
    /// `(a, , c) := f(x)`: outputs of one call to several places.
    AssignOutputs {
        places: Vec<Option<Place>>,
        func: FnId,
        args: Vec<Option<FnExpr>>,
        span: Span,
    },
    If {
        branches: Vec<(FnExpr, Vec<Stmt>)>,
        otherwise: Vec<Stmt>,
    },
    For {
        slot: u32,
        range: FnExpr,
        body: Vec<Stmt>,
        span: Span,
    },
    While {
        condition: FnExpr,
        body: Vec<Stmt>,
        span: Span,
    },
    Break,
    Return,
    /// `assert(condition, message, level)`; `warning` for
    /// `AssertionLevel.warning` (reported, the call goes on).
    Assert {
        condition: FnExpr,
        message: FnExpr,
        warning: bool,
        span: Span,
    },
    /// A call whose outputs (if any) are not used.
    Call(FnExpr),
}

#[cfg(test)]
mod tests;
