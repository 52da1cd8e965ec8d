//! The abstract syntax tree of a `.vib` file. Every node carries its span.
//! Names here are still strings: resolution to indices happens in
//! `instantiate`.

use crate::diagnostic::Span;

#[derive(Clone, Debug, PartialEq)]
pub struct Ident {
    pub name: String,
    pub span: Span,
}

/// A dotted name such as `Translational.Mass`.
#[derive(Clone, Debug, PartialEq)]
pub struct Name {
    pub parts: Vec<Ident>,
    pub span: Span,
}

impl Name {
    pub fn dotted(&self) -> String {
        let parts: Vec<&str> = self.parts.iter().map(|p| p.name.as_str()).collect();
        parts.join(".")
    }
}

#[derive(Clone, Debug, Default)]
pub struct StoredDefinition {
    pub within: Option<Name>,
    pub classes: Vec<ClassDef>,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ClassKind {
    Package,
    Model,
    Block,
    Connector,
    Type,
    Record,
    Class,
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
        }
    }
}

#[derive(Clone, Debug)]
pub struct ClassDef {
    pub name: Ident,
    pub kind: ClassKind,
    pub partial: bool,
    pub doc: Option<String>,
    pub body: ClassBody,
    /// The whole definition, from its first keyword to the closing name.
    pub span: Span,
}

#[derive(Clone, Debug)]
pub enum ClassBody {
    Long(Composition),
    Short(ShortClass),
}

/// `type Length = Real(unit = "m");`, `connector RealInput = input Real;`
#[derive(Clone, Debug)]
pub struct ShortClass {
    pub causality: Causality,
    pub base: Name,
    pub subscripts: Vec<Subscript>,
    pub modification: Option<Modification>,
}

#[derive(Clone, Debug, Default)]
pub struct Composition {
    pub elements: Vec<Element>,
    pub equations: Vec<Equation>,
    pub initial_equations: Vec<Equation>,
    /// Class annotations (`annotation(experiment(...));`).
    pub annotations: Vec<Modification>,
}

#[derive(Clone, Debug)]
pub enum Element {
    Import(Import),
    Extends(Extends),
    Class(ClassDef),
    Component(Component),
}

#[derive(Clone, Debug)]
pub enum ImportKind {
    /// `import A.B;` makes `B` mean `A.B`.
    Single(Name),
    /// `import A.B.*;` makes every class of `A.B` visible.
    Wildcard(Name),
    /// `import X = A.B;`
    Alias(Ident, Name),
}

#[derive(Clone, Debug)]
pub struct Import {
    pub kind: ImportKind,
    pub span: Span,
}

#[derive(Clone, Debug)]
pub struct Extends {
    pub base: Name,
    pub modification: Option<Modification>,
    pub protected: bool,
    pub span: Span,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum Variability {
    #[default]
    Continuous,
    Discrete,
    Parameter,
    Constant,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum Causality {
    #[default]
    None,
    Input,
    Output,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub struct Prefixes {
    pub flow: bool,
    pub stream: bool,
    pub variability: Variability,
    pub causality: Causality,
}

/// One declared name of a component clause (`Real a, b;` gives two).
#[derive(Clone, Debug)]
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
}

/// `(a = 1, b(start = 2)) = expr`
#[derive(Clone, Debug)]
pub struct Modification {
    pub args: Vec<ModArg>,
    pub binding: Option<Expr>,
    pub span: Span,
}

#[derive(Clone, Debug)]
pub struct ModArg {
    pub each: bool,
    pub is_final: bool,
    pub name: Name,
    pub modification: Option<Modification>,
    pub span: Span,
}

#[derive(Clone, Debug)]
pub enum Subscript {
    Colon(Span),
    Expr(Expr),
}

#[derive(Clone, Debug)]
pub struct RefPart {
    pub ident: Ident,
    pub subscripts: Vec<Subscript>,
}

/// `a.b[i].c`
#[derive(Clone, Debug)]
pub struct ComponentRef {
    pub parts: Vec<RefPart>,
    pub span: Span,
}

impl ComponentRef {
    /// The reference as written, subscripts shown as source text.
    pub fn display(&self, src: &crate::diagnostic::SourceMap) -> String {
        src.snippet(self.span).split_whitespace().collect::<Vec<_>>().join("")
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum UnOp {
    Neg,
    Plus,
    Not,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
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

#[derive(Clone, Debug)]
pub struct Expr {
    pub kind: ExprKind,
    pub span: Span,
}

#[derive(Clone, Debug)]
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
    /// `(a, b)`: only valid as the left side of a function-call equation,
    /// which the subset does not have; kept so the error can point at it.
    Tuple(Vec<Expr>),
}

#[derive(Clone, Debug)]
pub struct Equation {
    pub kind: EquationKind,
    pub span: Span,
}

#[derive(Clone, Debug)]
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
}
