//! The abstract syntax tree of a `.vib` (Modelica 3.6) file.
//!
//! In: built by `syntax::build` from pest's parse tree. Out: every construct
//! of the specification's grammar, each node with its span, so that a later
//! stage can name an unsupported construct where it is written (E0310).
//! Must not: resolve names (they are still strings; resolution to indices
//! happens in `instantiate`) or drop a construct that changes the meaning
//! of a model.

use crate::diagnostic::Span;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ident {
    pub name: String,
    pub span: Span,
}

/// A dotted name such as `Translational.Mass`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Name {
    pub parts: Vec<Ident>,
    pub span: Span,
    /// Written with a leading dot (`.Modelica.Units.SI.Time`): looked up
    /// from the top level, not from the enclosing classes.
    pub global: bool,
}

impl Name {
    pub fn dotted(&self) -> String {
        let parts: Vec<&str> = self.parts.iter().map(|p| p.name.as_str()).collect();
        parts.join(".")
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StoredDefinition {
    pub within: Option<Name>,
    pub classes: Vec<ClassDef>,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ClassKind {
    Package,
    Model,
    Block,
    Connector,
    Type,
    Record,
    Class,
    Function,
    /// `operator`: a package of operator functions of an operator record.
    Operator,
    OperatorRecord,
    OperatorFunction,
    ExpandableConnector,
}

impl ClassKind {
    pub fn keyword(self) -> &'static str {
        match self {
            ClassKind::Package => "package",
            ClassKind::Model => "model",
            ClassKind::Block => "block",
            ClassKind::Connector => "connector",
            ClassKind::Type => "type",
            ClassKind::Record => "record",
            ClassKind::Class => "class",
            ClassKind::Function => "function",
            ClassKind::Operator => "operator",
            ClassKind::OperatorRecord => "operator record",
            ClassKind::OperatorFunction => "operator function",
            ClassKind::ExpandableConnector => "expandable connector",
        }
    }
}

/// `pure` / `impure` before `function`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Purity {
    #[default]
    Unspecified,
    Pure,
    Impure,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClassDef {
    pub name: Ident,
    pub kind: ClassKind,
    pub partial: bool,
    pub doc: Option<String>,
    pub body: ClassBody,
    /// The whole definition, from its first keyword to the closing name.
    pub span: Span,
    pub encapsulated: bool,
    pub purity: Purity,
    /// The element prefixes of a class defined inside another class (or
    /// redeclared in a modifier). `final` also for a top-level class.
    pub is_final: bool,
    pub redeclare: bool,
    pub replaceable: bool,
    pub inner: bool,
    pub outer: bool,
    /// `replaceable model M = N constrainedby C(...)`.
    pub constrainedby: Option<ConstrainingClause>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ClassBody {
    Long(Composition),
    Short(ShortClass),
    /// `type E = enumeration(a "doc", b);`; `enumeration(:)` is `open`.
    Enumeration {
        literals: Vec<EnumLiteral>,
        open: bool,
    },
    /// `class extends Name(mods) ... end Name;`: extends the inherited
    /// replaceable class `Name` (the class's own name).
    Extends(ExtendsClass),
    /// `type DF = der(f, x, y);`: the partial derivative of function `f`.
    Der {
        function: Name,
        wrt: Vec<Ident>,
    },
}

impl ClassBody {
    /// The elements, equations and sections of a long class, whether
    /// written `model M ...` or `model extends M ...`.
    pub fn composition(&self) -> Option<&Composition> {
        match self {
            ClassBody::Long(c) => Some(c),
            ClassBody::Extends(x) => Some(&x.composition),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExtendsClass {
    pub modification: Option<Modification>,
    pub composition: Composition,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EnumLiteral {
    pub name: Ident,
    pub doc: Option<String>,
}

/// `constrainedby Base(mods) "doc" annotation(...)`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConstrainingClause {
    pub base: Name,
    pub modification: Option<Modification>,
    pub doc: Option<String>,
    pub annotation: Option<Modification>,
    pub span: Span,
}

/// `type Length = Real(unit = "m");`, `connector RealInput = input Real;`
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ShortClass {
    pub causality: Causality,
    pub base: Name,
    pub subscripts: Vec<Subscript>,
    pub modification: Option<Modification>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Composition {
    pub elements: Vec<Element>,
    pub equations: Vec<Equation>,
    pub initial_equations: Vec<Equation>,
    /// Class annotations (`annotation(experiment(...));`).
    pub annotations: Vec<Modification>,
    pub algorithms: Vec<Algorithm>,
    pub initial_algorithms: Vec<Algorithm>,
    /// `external "C" y = f(x) annotation(...);` (functions only).
    pub external: Option<External>,
}

/// `external ["language"] [[out =] f(args)] [annotation(...)];`
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct External {
    pub language: Option<String>,
    pub call: Option<ExternalCall>,
    pub annotation: Option<Modification>,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExternalCall {
    pub output: Option<ComponentRef>,
    pub function: Ident,
    pub args: Vec<Expr>,
}

/// One `algorithm` (or `initial algorithm`) section.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Algorithm {
    pub statements: Vec<Statement>,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Element {
    Import(Import),
    Extends(Extends),
    Class(ClassDef),
    Component(Component),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ImportKind {
    /// `import A.B;` makes `B` mean `A.B`. `import A.{B, C};` is written
    /// into the tree as `import A.B; import A.C;`, as the specification
    /// defines it, each with the span of the whole clause.
    Single(Name),
    /// `import A.B.*;` makes every class of `A.B` visible.
    Wildcard(Name),
    /// `import X = A.B;`
    Alias(Ident, Name),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Import {
    pub kind: ImportKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Extends {
    pub base: Name,
    pub modification: Option<Modification>,
    pub protected: bool,
    pub span: Span,
    pub annotation: Option<Modification>,
    /// `break x`, `break connect(a, b)` in the modifier (selective model
    /// extension, Modelica 3.6).
    pub breaks: Vec<InheritanceBreak>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InheritanceBreak {
    pub kind: BreakKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum BreakKind {
    /// `break x`: the inherited element `x` is not inherited.
    Element(Ident),
    /// `break connect(a, b)`: the inherited connection is not inherited.
    Connect(ComponentRef, ComponentRef),
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
pub enum Variability {
    #[default]
    Continuous,
    Discrete,
    Parameter,
    Constant,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Causality {
    #[default]
    None,
    Input,
    Output,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Prefixes {
    pub flow: bool,
    pub stream: bool,
    pub variability: Variability,
    pub causality: Causality,
}

/// One declared name of a component clause (`Real a, b;` gives two).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Component {
    pub prefixes: Prefixes,
    pub type_name: Name,
    pub type_subscripts: Vec<Subscript>,
    pub name: Ident,
    pub subscripts: Vec<Subscript>,
    pub modification: Option<Modification>,
    pub doc: Option<String>,
    pub protected: bool,
    /// Declared `final`: no modifier may change it.
    pub is_final: bool,
    pub span: Span,
    /// `Real x if c;`: the component exists only when `c` is true.
    pub condition: Option<Expr>,
    pub inner: bool,
    pub outer: bool,
    pub replaceable: bool,
    pub redeclare: bool,
    pub constrainedby: Option<ConstrainingClause>,
    /// The declaration's annotation (`annotation(Evaluate = true)`).
    pub annotation: Option<Modification>,
}

/// `(a = 1, b(start = 2)) = expr`
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Modification {
    pub args: Vec<ModArg>,
    pub binding: Option<Expr>,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModArg {
    pub each: bool,
    pub is_final: bool,
    /// The modified element; for a redeclaration, the name of the
    /// redeclared class or component.
    pub name: Name,
    pub modification: Option<Modification>,
    pub span: Span,
    /// `redeclare ...` in a modifier.
    pub redeclare: bool,
    /// `replaceable ...` in a modifier (with or without `redeclare`).
    pub replaceable: bool,
    /// The new element of `redeclare model M = N`, `redeclare Real x`,
    /// `replaceable package Medium = ...`; `None` for a plain modifier.
    pub element: Option<Box<ModElement>>,
    pub constrainedby: Option<ConstrainingClause>,
}

/// The element declared by a redeclaration or a replaceable in a modifier.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ModElement {
    Class(ClassDef),
    Component(Component),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum Subscript {
    Colon(Span),
    Expr(Expr),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RefPart {
    pub ident: Ident,
    pub subscripts: Vec<Subscript>,
}

/// `a.b[i].c`
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ComponentRef {
    pub parts: Vec<RefPart>,
    pub span: Span,
    /// Written with a leading dot: looked up from the top level.
    pub global: bool,
}

impl ComponentRef {
    /// The reference as written, subscripts shown as source text.
    pub fn display(&self, src: &crate::diagnostic::SourceMap) -> String {
        src.snippet(self.span).split_whitespace().collect::<Vec<_>>().join("")
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum UnOp {
    Neg,
    Plus,
    Not,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    /// `.*`, `./`, `.^`: element-wise on arrays (the same as `*`, `/`, `^`
    /// on scalars).
    ElemMul,
    ElemDiv,
    ElemPow,
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
    And,
    Or,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Expr {
    pub kind: ExprKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ExprKind {
    Number {
        value: f64,
        integer: bool,
    },
    String(String),
    Bool(bool),
    Ref(ComponentRef),
    Call {
        func: Name,
        args: Vec<Expr>,
        named: Vec<(Ident, Expr)>,
    },
    Unary {
        op: UnOp,
        operand: Box<Expr>,
    },
    Binary {
        op: BinOp,
        lhs: Box<Expr>,
        rhs: Box<Expr>,
    },
    If {
        branches: Vec<(Expr, Expr)>,
        otherwise: Box<Expr>,
    },
    Array(Vec<Expr>),
    Range {
        start: Box<Expr>,
        step: Option<Box<Expr>>,
        stop: Box<Expr>,
    },
    /// `(a, b)`, `(a, , c)`, `()`: an output expression list, valid as the
    /// left side of a function-call equation; an absent slot is `None`.
    Tuple(Vec<Option<Expr>>),
    /// `end` in a subscript: the size of the dimension.
    End,
    /// `[a, b; c, d]`: rows of a matrix.
    Matrix(Vec<Vec<Expr>>),
    /// `{f(i) for i in 1:n}`, and the argument of a reduction such as
    /// `sum(x[i] for i in 1:n)` (a call whose single argument is this).
    Comprehension {
        body: Box<Expr>,
        indices: Vec<(Ident, Option<Expr>)>,
    },
    /// `function f(a = 1)` passed as an argument.
    FunctionPartial {
        func: Name,
        named: Vec<(Ident, Expr)>,
    },
    /// `(f(x))[2]`: subscripts on a parenthesized expression.
    Index {
        base: Box<Expr>,
        subscripts: Vec<Subscript>,
    },
    /// `break` as a modifier value (`x = break`): removes the binding.
    Break,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Equation {
    pub kind: EquationKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum EquationKind {
    Simple {
        lhs: Expr,
        rhs: Expr,
    },
    /// A function call standing as an equation, e.g. `assert(x > 0, "...")`.
    Call(Expr),
    Connect {
        a: ComponentRef,
        b: ComponentRef,
    },
    For {
        indices: Vec<(Ident, Option<Expr>)>,
        body: Vec<Equation>,
    },
    If {
        branches: Vec<(Expr, Vec<Equation>)>,
        otherwise: Vec<Equation>,
    },
    /// `when c1 then ... elsewhen c2 then ... end when`.
    When {
        branches: Vec<(Expr, Vec<Equation>)>,
    },
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Statement {
    pub kind: StatementKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum StatementKind {
    /// `x := e;`
    Assign {
        lhs: ComponentRef,
        rhs: Expr,
    },
    /// `f(x);`
    Call(Expr),
    /// `(a, , c) := f(x);`
    TupleAssign {
        outputs: Vec<Option<Expr>>,
        call: Expr,
    },
    If {
        branches: Vec<(Expr, Vec<Statement>)>,
        otherwise: Vec<Statement>,
    },
    For {
        indices: Vec<(Ident, Option<Expr>)>,
        body: Vec<Statement>,
    },
    While {
        condition: Expr,
        body: Vec<Statement>,
    },
    When {
        branches: Vec<(Expr, Vec<Statement>)>,
    },
    Break,
    Return,
}
