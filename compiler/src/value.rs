//! Compile-time values: what evaluating a parameter expression yields.
//!
//! In: nothing (plain data). Out: [`Value`], produced by the evaluator of
//! `instantiate` and by the built-in functions (`builtins::eval_call`),
//! read by `flatten` and by the function interpreter (also at run time:
//! serialized with the functions). Must not: depend on any other module of the crate,
//! so that the built-ins and the evaluator both sit above it.

/// A compile-time value.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Value {
    Real(f64),
    Int(i64),
    Bool(bool),
    Str(String),
    /// An enumeration literal such as `StateSelect.prefer`.
    Enum(EnumValue),
    Array(Vec<Value>),
    /// A record value (`Frames.Orientation(T = …, w = …)`): its fields in
    /// the declaration order of the record class.
    Record(Box<Record>),
}

/// The value of a record: the record class and its fields.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Record {
    /// The record class's full name.
    pub class: String,
    pub fields: Vec<(String, Value)>,
}

impl Record {
    /// The field named `name`.
    pub fn field(&self, name: &str) -> Option<&Value> {
        self.fields.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }
    pub fn field_mut(&mut self, name: &str) -> Option<&mut Value> {
        self.fields.iter_mut().find(|(n, _)| n == name).map(|(_, v)| v)
    }
}

/// A literal of an enumeration type.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnumValue {
    /// The type: `StateSelect`, or a user type's full name.
    pub ty: String,
    pub literal: String,
    /// `Integer(e)`: the literal's position, from 1.
    pub index: i64,
}

impl Value {
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::Real(_) => "Real",
            Value::Int(_) => "Integer",
            Value::Bool(_) => "Boolean",
            Value::Str(_) => "String",
            Value::Enum(_) => "enumeration literal",
            Value::Array(_) => "array",
            Value::Record(_) => "record",
        }
    }
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Real(x) => Some(*x),
            Value::Int(n) => Some(*n as f64),
            _ => None,
        }
    }
}

/// A tree of scalars: a value, or (in `flatten`) a lowered expression.
/// Slices and matrix literals are written once over it.
pub trait Tree: Sized + Clone {
    /// The elements, if an array.
    fn items(&self) -> Option<&[Self]>;
    /// The elements, if an array; else the scalar back.
    fn into_items(self) -> Result<Vec<Self>, Self>;
    fn array(items: Vec<Self>) -> Self;
    /// The number of dimensions.
    fn rank(&self) -> usize {
        self.items().map_or(0, |items| 1 + items.first().map_or(0, Tree::rank))
    }
}

impl Tree for Value {
    fn items(&self) -> Option<&[Value]> {
        match self {
            Value::Array(items) => Some(items),
            _ => None,
        }
    }
    fn into_items(self) -> Result<Vec<Value>, Value> {
        match self {
            Value::Array(items) => Ok(items),
            x => Err(x),
        }
    }
    fn array(items: Vec<Value>) -> Value {
        Value::Array(items)
    }
}
