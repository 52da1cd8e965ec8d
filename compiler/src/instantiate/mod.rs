//! Instantiation: the AST of the user's file and the standard library in,
//! an instance tree out. Each node is a component (a model instance, an
//! array, or a scalar of a built-in type) with its merged modifiers.
//!
//! This stage resolves class names, applies `extends` and modifiers
//! (outer over inner) and evaluates structural parameters (array sizes).
//! A construct it meets that vibc does not support yet is E0310
//! (`unsupported`). It must not create equations: that is `flatten`'s job.

pub mod classes;
pub mod eval;
pub mod functions;
mod initial_parameters;
mod inner_outer;
pub mod modification;
pub mod redeclare;
mod replace;
pub mod unsupported;

#[cfg(test)]
mod loading_tests;
#[cfg(test)]
mod redeclare_tests;

use crate::diagnostic::{did_you_mean, Diagnostic, Span};
use crate::syntax::ast::*;
use crate::value::Value;
use classes::{Builtin, ClassId, ClassRef, Classes};
use eval::{Ctx, EvalError, Evaluator};
use modification::{merge, Mod};

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct InstId(pub u32);

/// Attributes a built-in scalar accepts as modifiers.
pub const REAL_ATTRIBUTES: &[&str] =
    &["start", "fixed", "unit", "displayUnit", "min", "max", "nominal", "stateSelect", "quantity"];
const OTHER_ATTRIBUTES: &[&str] = &["start", "fixed", "min", "max", "quantity"];

pub struct Instance<'a> {
    /// Last segment, e.g. `m[3]` or `mass`; an array's element has the
    /// array's name with its indices (`x[1,2]`). The full path
    /// (`chain.m[3]`) is [`path`]'s: kept for every node it was the
    /// tree's largest part after the modifications.
    pub name: String,
    pub parent: Option<InstId>,
    pub kind: InstKind<'a>,
    /// In declaration order (for arrays: element order).
    pub children: Vec<InstId>,
    pub decl: Option<&'a Component>,
    pub prefixes: Prefixes,
    /// Is this a connector (or an element of an array of connectors)?
    pub connector: bool,
    pub protected: bool,
    pub span: Span,
}

pub enum InstKind<'a> {
    Model {
        class: ClassId,
        /// Equations of the class and its bases, each with the class it
        /// was written in.
        equations: Vec<(&'a Equation, ClassId)>,
        initial_equations: Vec<(&'a Equation, ClassId)>,
    },
    Array {
        len: usize,
        /// The sizes of the elements (`x[0, 2]`: `[2]`), which an empty
        /// array keeps although it has no element to show them.
        inner: Vec<usize>,
    },
    Scalar {
        ty: Builtin,
        /// The attribute modifiers (`unit`, `start`, `fixed`, …); the
        /// value's modifier is `binding`. Flattening takes them
        /// ([`InstanceTree::take_attributes`]) and frees them once the flat
        /// variables hold their values, except the `start` of a parameter
        /// without a binding, which a late evaluation of it may still read.
        attrs: Vec<modification::ModItem<'a>>,
        binding: Option<modification::Binding<'a>>,
    },
    /// A component whose type could not be resolved; errors about it were
    /// reported, and references into it are silently accepted.
    Error,
    /// An `outer` component: references to it are references to `inner`,
    /// the matching `inner` component of an enclosing instance
    /// ([`child_by_name`] follows it). It has no variables or equations.
    Outer { inner: InstId },
}

pub struct InstanceTree<'a> {
    pub nodes: Vec<Instance<'a>>,
    pub root: InstId,
    pub root_class: ClassId,
    /// Conditional components whose condition is false, by the instance
    /// they would be in and their name: they do not exist, and connections
    /// to them are dropped (Modelica §4.4.5).
    pub absent: std::collections::HashSet<(InstId, String)>,
    /// The `algorithm` and `initial algorithm` sections of the model
    /// instances (their classes' and their bases'), in the order met.
    pub algorithms: Vec<AlgorithmOf<'a>>,
    /// The initial equations that became the bindings of parameters
    /// declared `fixed = false` (`initial_parameters`): flattening skips
    /// them.
    pub computed_by_initial_equations: std::collections::HashSet<initial_parameters::EquationAt>,
    /// The external objects (components of a class that `extends
    /// ExternalObject`, MSL's tables), by instance: their class, whose
    /// `constructor` and `destructor` the run calls.
    pub objects: std::collections::HashMap<InstId, ClassId>,
}

/// An algorithm section of a model instance, with the class it is written in.
pub struct AlgorithmOf<'a> {
    pub instance: InstId,
    pub section: &'a Algorithm,
    pub lexical: ClassId,
    pub initial: bool,
}

impl<'a> InstanceTree<'a> {
    pub fn node(&self, id: InstId) -> &Instance<'a> {
        &self.nodes[id.0 as usize]
    }

    /// The full path of instance `id` ([`path`]).
    pub fn path(&self, id: InstId) -> String {
        path(&self.nodes, id)
    }

    /// Moves every scalar's attribute modifiers out of the tree, by node
    /// (empty for the other nodes), so that flattening can free them once
    /// the flat variables hold their values. A parameter or constant
    /// without a binding keeps a copy of its `start`: evaluating it reads
    /// that.
    pub fn take_attributes(&mut self) -> Vec<Vec<modification::ModItem<'a>>> {
        let fixed_in_time = |v: Variability| matches!(v, Variability::Parameter | Variability::Constant);
        let take = |node: &mut Instance<'a>| {
            let InstKind::Scalar { attrs, binding, .. } = &mut node.kind else { return Vec::new() };
            let taken = std::mem::take(attrs);
            if binding.is_none() && fixed_in_time(node.prefixes.variability) {
                attrs.extend(modification::item(&taken, "start").cloned());
            }
            taken
        };
        self.nodes.iter_mut().map(take).collect()
    }
}

/// Finds a child by name (not for array elements); an `outer` child is
/// its `inner` component.
pub fn child_by_name(nodes: &[Instance<'_>], id: InstId, name: &str) -> Option<InstId> {
    let c = nodes[id.0 as usize].children.iter().copied().find(|c| nodes[c.0 as usize].name == name)?;
    match nodes[c.0 as usize].kind {
        InstKind::Outer { inner } => Some(inner),
        _ => Some(c),
    }
}

/// The full path of instance `id`, e.g. `chain.m[3]`; empty for the model
/// itself. An array element's name holds the array's name and its
/// indices, so the arrays on the way are skipped.
pub fn path(nodes: &[Instance<'_>], id: InstId) -> String {
    let n = &nodes[id.0 as usize];
    match n.parent {
        Some(parent) => child_path(nodes, parent, &n.name),
        None => String::new(),
    }
}

/// The full path of a child `name` of instance `parent` (made or about to
/// be made).
pub fn child_path(nodes: &[Instance<'_>], parent: InstId, name: &str) -> String {
    let skip_arrays = |mut id: InstId| {
        while let (InstKind::Array { .. }, Some(up)) = (&nodes[id.0 as usize].kind, nodes[id.0 as usize].parent) {
            id = up;
        }
        id
    };
    let mut names = vec![name];
    let mut at = skip_arrays(parent);
    while let Some(up) = nodes[at.0 as usize].parent {
        names.push(&nodes[at.0 as usize].name);
        at = skip_arrays(up);
    }
    names.reverse();
    names.join(".")
}

/// Where to point when talking about an instance to the user: the
/// declaration, in the simulated model, of the outermost component on its
/// path.
pub fn user_span(nodes: &[Instance<'_>], mut id: InstId) -> Span {
    loop {
        let n = &nodes[id.0 as usize];
        match n.parent {
            Some(p) if nodes[p.0 as usize].parent.is_none() => return n.span,
            Some(p) => id = p,
            None => return n.span,
        }
    }
}

/// Where a class says `extends ExternalObject;` (Modelica's external C
/// data), if it does.
pub(crate) fn extends_external_object(def: &ClassDef) -> Option<Span> {
    def.body.composition()?.elements.iter().find_map(|e| match e {
        Element::Extends(x) if x.base.dotted() == "ExternalObject" => Some(x.base.span),
        _ => None,
    })
}

/// Instance nesting deeper than this is reported as recursive.
const MAX_DEPTH: usize = 64;

struct Instantiator<'a, 'c, 'd> {
    classes: &'c Classes<'a>,
    nodes: Vec<Instance<'a>>,
    eval: Evaluator,
    diags: &'d mut Vec<Diagnostic>,
    /// Where an unsupported construct was already reported (a class used
    /// by several instances gives one error, not one per instance).
    unsupported_at: std::collections::HashSet<Span>,
    /// Conditional components left out (see [`InstanceTree::absent`]).
    absent: std::collections::HashSet<(InstId, String)>,
    /// See [`InstanceTree::algorithms`].
    algorithms: Vec<AlgorithmOf<'a>>,
    /// Default `inner` components added at the top level for `outer`
    /// ones that found none (`inner_outer.rs`).
    default_inners: Vec<InstId>,
    /// See [`InstanceTree::objects`].
    objects: std::collections::HashMap<InstId, ClassId>,
}

/// Builds the instance tree of class `root`, with `top_mod` (from `--set`)
/// applied to it.
pub fn instantiate<'a>(
    classes: &Classes<'a>,
    root: ClassId,
    top_mod: impl FnOnce(InstId, &mut Vec<Diagnostic>) -> Mod<'a>,
    diags: &mut Vec<Diagnostic>,
) -> (InstanceTree<'a>, Evaluator) {
    let def = classes.def(root);
    let mut inst = Instantiator {
        classes,
        nodes: Vec::new(),
        eval: Evaluator::default(),
        diags,
        unsupported_at: Default::default(),
        absent: std::collections::HashSet::new(),
        algorithms: Vec::new(),
        default_inners: Vec::new(),
        objects: Default::default(),
    };
    let root_id = inst.push(Instance {
        name: String::new(),
        parent: None,
        kind: InstKind::Error,
        children: Vec::new(),
        decl: None,
        prefixes: Prefixes::default(),
        connector: def.kind == ClassKind::Connector,
        protected: false,
        span: def.name.span,
    });
    let m = top_mod(root_id, inst.diags);
    if let Some(d) = unsupported::class_kind(def, classes.full_name(root), def.name.span) {
        inst.diags.push(d);
    } else {
        match &def.body {
            ClassBody::Long(_) => {
                inst.nodes[0].kind =
                    InstKind::Model { class: root, equations: Vec::new(), initial_equations: Vec::new() };
                inst.elaborate(root_id, root, m, 0);
                let defaults = std::mem::take(&mut inst.default_inners);
                inst.nodes[0].children.extend(defaults);
            }
            ClassBody::Extends(_) => {
                inst.diags.extend(unsupported::class_body(def, classes.full_name(root), def.name.span));
            }
            ClassBody::Short(_) | ClassBody::Enumeration { .. } | ClassBody::Der { .. } => {
                inst.diags.push(
                    Diagnostic::error("E0206", format!("`{}` is a short class definition, not a model", def.name.name))
                        .at(def.name.span, "cannot be simulated"),
                );
            }
        }
    }
    let computed_by_initial_equations = inst.bind_initial_parameters();
    // The nodes grew by doubling; flattening, the front end's peak, runs
    // while the tree is alive (issue 20: up to 28 MB at 10,000 masses).
    inst.nodes.shrink_to_fit();
    let tree = InstanceTree {
        nodes: inst.nodes,
        root: root_id,
        root_class: root,
        absent: inst.absent,
        algorithms: inst.algorithms,
        computed_by_initial_equations,
        objects: inst.objects,
    };
    (tree, inst.eval)
}

/// A component collected from a class and its bases.
struct Collected<'a> {
    comp: &'a Component,
    lexical: ClassId,
    m: Mod<'a>,
    /// Made `final` by an `extends` modifier: no outer modifier may change it.
    is_final: Option<Span>,
}

impl<'a, 'c, 'd> Instantiator<'a, 'c, 'd> {
    fn push(&mut self, inst: Instance<'a>) -> InstId {
        self.nodes.push(inst);
        InstId(self.nodes.len() as u32 - 1)
    }

    /// Reports an unsupported construct (E0310) once per source location.
    fn unsupported(&mut self, d: Diagnostic) {
        let at = d.labels.first().map(|l| l.span);
        if at.is_none_or(|s| self.unsupported_at.insert(s)) {
            self.diags.push(d);
        }
    }

    /// Looks up a type name written in class `scope` and used in instance
    /// `at`, seeing the classes redeclared there; a global name (`.A.B`)
    /// from the top level. Also gives the instance whose redeclarations
    /// the class's own names see (where a redeclaration was written).
    fn lookup(&self, at: InstId, scope: Option<ClassId>, name: &Name) -> Result<(ClassRef, InstId), Diagnostic> {
        if let Some(r) = self.eval.redeclared.find(self.classes, &self.nodes, at, scope, name) {
            return r;
        }
        self.classes.lookup(if name.global { None } else { scope }, name).map(|r| (r, at))
    }

    /// Fills a model instance: collects its elements through `extends`,
    /// merges modifiers and instantiates every component.
    fn elaborate(&mut self, node: InstId, class: ClassId, m: Mod<'a>, depth: usize) {
        // Classes redeclared by the outer modifier, before anything is
        // looked up in the class.
        let m = self.redeclare_classes(node, class, m);
        let mut items: Vec<Collected<'a>> = Vec::new();
        let mut eqs = Vec::new();
        let mut ieqs = Vec::new();
        let mut stack = vec![class];
        self.collect(class, node, Mod::default(), &mut items, &mut eqs, &mut ieqs, &mut stack);
        if let InstKind::Model { equations, initial_equations, .. } = &mut self.nodes[node.0 as usize].kind {
            *equations = eqs;
            *initial_equations = ieqs;
        }

        // The same declaration inherited twice (through two bases) is one
        // element (Modelica §7.1.3); other duplicate names are errors.
        let mut seen: std::collections::HashSet<*const Component> = Default::default();
        items.retain(|it| seen.insert(it.comp as *const Component));
        for (i, it) in items.iter().enumerate() {
            if let Some(prev) = items[..i].iter().find(|p| p.comp.name.name == it.comp.name.name) {
                self.diags.push(
                    Diagnostic::error("E0204", format!("`{}` is declared twice", it.comp.name.name))
                        .at(it.comp.name.span, "declared again here")
                        .also(prev.comp.name.span, "first declared here")
                        .hint("give each component its own name"),
                );
            }
        }
        let names: Vec<&str> = items.iter().map(|i| i.comp.name.name.as_str()).collect();
        self.check_mod_names(&m, &names, class);

        // Outer modifier over the class's own; a record's binding is split
        // over its fields.
        let is_record = self.classes.def(class).kind == ClassKind::Record;
        let mut decls: Vec<(usize, Collected<'a>)> = Vec::new();
        for (i, it) in items.into_iter().enumerate() {
            if let (Some(fin), Some(outer)) = (it.is_final, m.item(&it.comp.name.name)) {
                self.diags.push(
                    Diagnostic::error("E0212", format!("`{}` is final and cannot be modified", it.comp.name.name))
                        .at(outer.span, "modified here")
                        .also(fin, "declared final here"),
                );
                decls.push((i, it));
                continue;
            }
            if let Some(r) = m.item(&it.comp.name.name).and_then(|o| o.redeclare) {
                let outer = m.child(&it.comp.name.name);
                decls.push((i, self.redeclare_component(node, it, r, outer)));
                continue;
            }
            let outer = if is_record { m.field(&it.comp.name.name) } else { m.child(&it.comp.name.name) };
            let merged = merge(outer, it.m, self.diags);
            decls.push((i, Collected { m: merged, ..it }));
        }
        // Scalars first, then components, then arrays, so that array sizes
        // can refer to parameters declared anywhere in the class.
        // `inner` components come before the other components, so that
        // the `outer` ones inside those find them.
        let priority = |c: &Collected<'a>| -> u8 {
            if !c.comp.subscripts.is_empty() || !c.comp.type_subscripts.is_empty() {
                3
            } else if c.comp.condition.is_some() {
                // After the scalars and the inner and outer components its
                // condition may read.
                2
            } else if matches!(self.lookup(node, Some(c.lexical), &c.comp.type_name), Ok((ClassRef::Builtin(_), _))) {
                0
            } else if matches!(
                self.lookup(node, Some(c.lexical), &c.comp.type_name),
                Ok((ClassRef::Class(t), _)) if self.classes.def(t).kind == ClassKind::Type
            ) && self.classes.type_dims(c.lexical, &c.comp.type_name).is_empty()
            {
                // Scalars of a `type` (`SI.Angle`, an enumeration) are
                // scalars too: a condition or size declared earlier may
                // name them.
                0
            } else if c.comp.inner || c.comp.outer {
                // An outer component only names its inner one: a
                // condition declared before it may read it.
                1
            } else {
                2
            }
        };
        let mut order: Vec<(u8, usize)> = decls.iter().map(|(i, c)| (priority(c), *i)).collect();
        order.sort();
        let order = arrays_in_dependency_order(order, &decls);
        let mut slots: Vec<Option<InstId>> = vec![None; decls.len()];
        let mut decls: Vec<Option<Collected<'a>>> = decls.into_iter().map(|(_, c)| Some(c)).collect();
        for (_, i) in order {
            let c = decls[i].take().expect("each declaration once");
            if !self.condition_holds(node, c.comp) {
                self.absent.insert((node, c.comp.name.name.clone()));
                continue;
            }
            let id = self.component(node, c, depth + 1);
            slots[i] = Some(id);
            self.nodes[node.0 as usize].children.push(id);
        }
        self.nodes[node.0 as usize].children = slots.into_iter().flatten().collect();
    }

    /// Collects components and equations of `class` and, recursively, of
    /// its base classes. `ext` holds the modifiers of the `extends` clauses
    /// that led here, outermost first.
    #[allow(clippy::too_many_arguments)]
    fn collect(
        &mut self,
        class: ClassId,
        node: InstId,
        ext: Mod<'a>,
        out: &mut Vec<Collected<'a>>,
        eqs: &mut Vec<(&'a Equation, ClassId)>,
        ieqs: &mut Vec<(&'a Equation, ClassId)>,
        stack: &mut Vec<ClassId>,
    ) {
        let def = self.classes.def(class);
        let Some(comp) = def.body.composition() else { return };
        for d in unsupported::composition(comp) {
            self.unsupported(d);
        }
        // Classes this class (or an `extends` modifier in it) redeclares,
        // before its bases are looked at; then the base a `class extends`
        // extends.
        self.redeclare_in_class(node, class, comp);
        let first_own = out.len();
        if let ClassBody::Extends(xc) = &def.body {
            if let Some(base) = self.class_extends_base(class, stack) {
                let own = Mod::from_ast(xc.modification.as_ref(), node, Some(class), self.diags);
                let combined = merge(ext.clone(), own, self.diags);
                stack.push(base);
                self.collect(base, node, combined, out, eqs, ieqs, stack);
                stack.pop();
            }
        }
        for el in &comp.elements {
            match el {
                Element::Extends(x) => {
                    for d in unsupported::extends_clause(x) {
                        self.unsupported(d);
                    }
                    let base = match self.lookup(node, Some(class), &x.base) {
                        Ok((r, _)) => r,
                        Err(d) => {
                            self.diags.push(d);
                            continue;
                        }
                    };
                    let base = match self.long_class_of(node, base, &x.base) {
                        Some(b) => b,
                        None => continue,
                    };
                    if stack.contains(&base) {
                        let cycle: Vec<&str> = stack.iter().map(|c| self.classes.full_name(*c)).collect();
                        self.diags.push(
                            Diagnostic::error(
                                "E0205",
                                format!("cyclic `extends`: {} → {}", cycle.join(" → "), self.classes.full_name(base)),
                            )
                            .at(x.base.span, "extends a class that extends this one")
                            .hint("a class cannot inherit from itself, directly or through its bases"),
                        );
                        continue;
                    }
                    let own = Mod::from_ast(x.modification.as_ref(), node, Some(class), self.diags);
                    let own_items = own.without_classes();
                    let combined = merge(ext.clone(), own, self.diags);
                    let before = out.len();
                    stack.push(base);
                    self.collect(base, node, combined.clone(), out, eqs, ieqs, stack);
                    stack.pop();
                    let names: Vec<&'a str> = out[before..].iter().map(|c| c.comp.name.name.as_str()).collect();
                    self.check_mod_names(&own_items, &names, base);
                }
                Element::Component(c) if c.redeclare => {
                    // Replaces the inherited element of its name (below).
                    for d in unsupported::component(c) {
                        self.unsupported(d);
                    }
                }
                Element::Component(c) => {
                    if let Some(r) = ext.item(&c.name.name).and_then(|i| i.redeclare) {
                        // `extends B(redeclare C c)`.
                        let it = Collected { comp: c, lexical: class, m: Mod::default(), is_final: None };
                        let collected = self.redeclare_component(node, it, r, ext.child(&c.name.name));
                        out.push(collected);
                        continue;
                    }
                    let own = Mod::from_ast(c.modification.as_ref(), node, Some(class), self.diags);
                    if let (true, Some(by)) = (c.is_final, ext.item(&c.name.name)) {
                        self.diags.push(
                            Diagnostic::error("E0212", format!("`{}` is final and cannot be modified", c.name.name))
                                .at(by.span, "modified here")
                                .also(c.name.span, "declared final here"),
                        );
                    }
                    let is_final = ext.item(&c.name.name).filter(|i| i.is_final).map(|i| i.span).or(if c.is_final {
                        Some(c.name.span)
                    } else {
                        None
                    });
                    let m = merge(ext.child(&c.name.name), own, self.diags);
                    out.push(Collected { comp: c, lexical: class, m, is_final });
                }
                // Nested classes are looked up where they are used; the
                // redeclared ones were recorded above.
                Element::Class(_) => {}
                Element::Import(_) => {}
            }
        }
        self.redeclare_elements(node, class, comp, &ext, &mut out[first_own..]);
        eqs.extend(comp.equations.iter().map(|e| (e, class)));
        ieqs.extend(comp.initial_equations.iter().map(|e| (e, class)));
        let sections =
            comp.algorithms.iter().map(|a| (a, false)).chain(comp.initial_algorithms.iter().map(|a| (a, true)));
        for (section, initial) in sections {
            self.algorithms.push(AlgorithmOf { instance: node, section, lexical: class, initial });
        }
    }

    /// The long class behind a class reference used in `extends`.
    fn long_class_of(&mut self, at: InstId, r: ClassRef, name: &Name) -> Option<ClassId> {
        let (mut r, mut at) = (r, at);
        for _ in 0..32 {
            match r {
                ClassRef::Builtin(b) => {
                    self.diags.push(
                        Diagnostic::error(
                            "E0310",
                            format!("extending the built-in type `{}` is not supported", b.name()),
                        )
                        .at(name.span, "not supported")
                        .hint("use a short class definition instead: `type T = Real(...);`"),
                    );
                    return None;
                }
                ClassRef::Class(c) => match &self.classes.def(c).body {
                    ClassBody::Long(_) | ClassBody::Extends(_) => return Some(c),
                    ClassBody::Short(s) => match self.lookup(at, self.classes.get(c).parent, &s.base) {
                        Ok(next) => (r, at) = next,
                        Err(d) => {
                            self.diags.push(d);
                            return None;
                        }
                    },
                    ClassBody::Enumeration { .. } | ClassBody::Der { .. } => {
                        let def = self.classes.def(c);
                        if let Some(d) = unsupported::class_body(def, self.classes.full_name(c), name.span) {
                            self.unsupported(d);
                        }
                        return None;
                    }
                },
            }
        }
        self.diags.push(Diagnostic::error("E0205", "cyclic short class definitions").at(name.span, "here"));
        None
    }

    /// Reports modifiers that name no element of the class.
    fn check_mod_names(&mut self, m: &Mod<'a>, names: &[&str], class: ClassId) {
        for item in &m.items {
            if !names.contains(&item.name.name.as_str()) {
                let mut d = Diagnostic::error(
                    "E0203",
                    format!(
                        "unknown modifier `{}`: class `{}` has no element of that name",
                        item.name.name,
                        self.classes.full_name(class)
                    ),
                )
                .at(item.name.span, "no such element");
                if let Some(best) = did_you_mean(&item.name.name, names.iter().copied()) {
                    d = d.hint(format!("did you mean `{best}`?"));
                } else if !names.is_empty() {
                    d = d.note(format!("elements of `{}`: {}", self.classes.full_name(class), names.join(", ")));
                }
                self.diags.push(d);
            }
        }
    }

    /// Whether a component exists: true without a condition; the value of
    /// its condition otherwise (a parameter expression, evaluated now, so
    /// its parameters are structural). An error in the condition is
    /// reported and the component kept, so that later errors still show.
    fn condition_holds(&mut self, parent: InstId, comp: &'a Component) -> bool {
        let Some(cond) = &comp.condition else { return true };
        let cx = Ctx { classes: self.classes, nodes: &self.nodes };
        match self.eval.eval(cx, cond, parent, &[]) {
            Ok(Value::Bool(b)) => b,
            Ok(v) => {
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!("the condition of `{}` must be Boolean, found {}", comp.name.name, v.type_name()),
                    )
                    .at(cond.span, "not a Boolean"),
                );
                true
            }
            Err(EvalError::NotParameter { name, span }) => {
                self.diags.push(
                    Diagnostic::error(
                        "E0305",
                        format!(
                            "the condition of the conditional component `{}` must be a parameter expression",
                            comp.name.name
                        ),
                    )
                    .at(cond.span, "depends on a variable")
                    .also(span, format!("`{name}` varies in time")),
                );
                true
            }
            Err(EvalError::Diag(d)) => {
                self.diags.push(d);
                true
            }
            Err(EvalError::Silent) => true,
            Err(EvalError::External { function, span }) => {
                self.diags.push(EvalError::external_needed(&function, span));
                true
            }
        }
    }

    /// Instantiates one declared component (an array or a single element),
    /// not `outer` (see `inner_outer.rs`).
    fn declared_component(&mut self, parent: InstId, c: Collected<'a>, depth: usize) -> InstId {
        let comp = c.comp;
        for d in unsupported::component(comp) {
            self.unsupported(d);
        }
        let resolved = self.lookup(parent, Some(c.lexical), &comp.type_name);
        // Sizes that come with the type (`type Axis = Real[3]`), after the
        // component's own.
        let type_dims: Vec<&'a Subscript>;
        let (target, m, causality, connector) = match resolved {
            Ok((r, ctx)) => {
                let (t, m, causality, connector, dims) = self.follow_short(r, c.m, ctx, &comp.type_name);
                type_dims = dims;
                (t, m, causality, connector)
            }
            Err(d) => {
                self.diags.push(d);
                let id = self.push(Instance {
                    name: comp.name.name.clone(),
                    parent: Some(parent),
                    kind: InstKind::Error,
                    children: Vec::new(),
                    decl: Some(comp),
                    prefixes: comp.prefixes,
                    connector: false,
                    protected: comp.protected,
                    span: comp.name.span,
                });
                return id;
            }
        };
        let mut prefixes = comp.prefixes;
        if prefixes.causality == Causality::None {
            prefixes.causality = causality;
        }
        // The prefixes of a structured component apply to its elements
        // (specification 4.5): the fields of a `parameter` record are
        // parameters, those of an `input` record inputs.
        let outer_prefixes = self.nodes[parent.0 as usize].prefixes;
        if outer_prefixes.variability > prefixes.variability {
            prefixes.variability = outer_prefixes.variability;
        }
        if prefixes.causality == Causality::None {
            prefixes.causality = outer_prefixes.causality;
        }
        let parent_connector = self.nodes[parent.0 as usize].connector;
        let connector = connector || (parent_connector && !matches!(target, Some(ClassRef::Builtin(_))));

        // Array dimensions (structural: evaluated now).
        let mut dims = Vec::new();
        let mut sized = true;
        let mut from_binding: Option<Option<Vec<usize>>> = None;
        for (k, s) in
            comp.subscripts.iter().chain(comp.type_subscripts.iter()).chain(type_dims.iter().copied()).enumerate()
        {
            match s {
                // `Real table[:, 2] = [0, 1; 1, 2]`: the size comes from
                // the binding.
                Subscript::Colon(sp) if m.binding.is_some() => {
                    let b = m.binding.clone().expect("checked");
                    let shape = from_binding.get_or_insert_with(|| self.binding_shape(&b)).clone();
                    match shape {
                        Some(shape) if k < shape.len() => dims.push(shape[k]),
                        Some(shape) => {
                            sized = false;
                            self.diags.push(
                                Diagnostic::error(
                                    "E0306",
                                    format!(
                                        "the binding has {} dimension(s), `:` asks for dimension {}",
                                        shape.len(),
                                        k + 1
                                    ),
                                )
                                .at(*sp, "size from the binding")
                                .at(b.expr.span, "the binding"),
                            );
                        }
                        None => sized = false,
                    }
                }
                Subscript::Colon(sp) => {
                    sized = false;
                    self.diags.push(
                        Diagnostic::error("E0305", "array size `:` must be given")
                            .at(*sp, "size not known")
                            .hint("give the size as an Integer parameter expression, or bind the array"),
                    )
                }
                Subscript::Expr(e) => match self.eval_integer(e, parent) {
                    Some(n) if n >= 0 => dims.push(n as usize),
                    Some(n) => {
                        sized = false;
                        self.diags.push(
                            Diagnostic::error("E0303", format!("array size {n} is negative")).at(e.span, "must be ≥ 0"),
                        )
                    }
                    None => sized = false,
                },
            }
        }
        // An array whose size is unknown (reported) is an error node, so
        // that references into it give no further errors.
        let target = target.filter(|_| sized);
        let Some(target) = target else {
            return self.push(Instance {
                name: comp.name.name.clone(),
                parent: Some(parent),
                kind: InstKind::Error,
                children: Vec::new(),
                decl: Some(comp),
                prefixes,
                connector,
                protected: comp.protected,
                span: comp.name.span,
            });
        };
        if dims.is_empty() {
            self.element(parent, comp.name.name.clone(), comp, target, m, prefixes, connector, depth)
        } else {
            let shape = ArrayShape { comp, target, prefixes, connector, depth };
            self.array(parent, comp.name.name.clone(), &shape, m, &dims)
        }
    }

    /// An array node of size `dims[0]` whose elements are arrays of the
    /// remaining sizes (`x[2, 3]`: `x[1]` and `x[2]`, each of `x[i,1]` to
    /// `x[i,3]`), the leaves instances of the component's type.
    fn array(&mut self, parent: InstId, name: String, a: &ArrayShape<'a>, m: Mod<'a>, dims: &[usize]) -> InstId {
        let n = dims[0];
        let arr = self.push(Instance {
            name: name.clone(),
            parent: Some(parent),
            kind: InstKind::Array { len: n, inner: dims[1..].to_vec() },
            children: Vec::with_capacity(n),
            decl: Some(a.comp),
            prefixes: a.prefixes,
            connector: a.connector,
            protected: a.comp.protected,
            span: a.comp.name.span,
        });
        for i in 1..=n {
            let el_name = indexed(&name, i);
            let el = if dims.len() > 1 {
                self.array(arr, el_name, a, m.select(i), &dims[1..])
            } else {
                self.element(arr, el_name, a.comp, a.target, m.select(i), a.prefixes, a.connector, a.depth)
            };
            self.nodes[arr.0 as usize].children.push(el);
        }
        arr
    }

    /// Follows short class definitions (`type Length = Real(unit = "m")`)
    /// to a built-in type or a long class, merging their modifiers.
    fn follow_short(
        &mut self,
        r: ClassRef,
        m: Mod<'a>,
        mut scope: InstId,
        name: &Name,
    ) -> (Option<ClassRef>, Mod<'a>, Causality, bool, Vec<&'a Subscript>) {
        let mut r = r;
        let mut m = m;
        let mut causality = Causality::None;
        let mut connector = false;
        let mut dims: Vec<&'a Subscript> = Vec::new();
        for _ in 0..32 {
            match r {
                ClassRef::Builtin(_) => return (Some(r), m, causality, connector, dims),
                ClassRef::Class(c) => {
                    let def = self.classes.def(c);
                    connector |= def.kind == ClassKind::Connector;
                    match &def.body {
                        ClassBody::Long(comp) => match classes::extends_builtin_only(comp) {
                            // `type T extends Real(unit = "m"); end T;` is the
                            // built-in type with the modifier of its extends.
                            Some(x) if self.classes.builtin_type(c, &x.base).is_some() => {
                                let inner = Mod::from_ast(x.modification.as_ref(), scope, Some(c), self.diags);
                                m = merge(m, inner, self.diags);
                                match self.lookup(scope, Some(c), &x.base) {
                                    Ok(next) => (r, scope) = next,
                                    Err(_) => return (Some(r), m, causality, connector, dims),
                                }
                            }
                            _ => return (Some(r), m, causality, connector, dims),
                        },
                        ClassBody::Extends(_) => return (Some(r), m, causality, connector, dims),
                        ClassBody::Enumeration { open: false, .. } => {
                            // A scalar whose values are the type's literals.
                            return (Some(ClassRef::Builtin(Builtin::Enumeration)), m, causality, connector, dims);
                        }
                        ClassBody::Enumeration { .. } | ClassBody::Der { .. } => {
                            if let Some(d) = unsupported::class_body(def, self.classes.full_name(c), name.span) {
                                self.unsupported(d);
                            }
                            return (None, m, causality, connector, dims);
                        }
                        ClassBody::Short(s) => {
                            if causality == Causality::None {
                                causality = s.causality;
                            }
                            // `type T = Real[3]`: an outer type's sizes come
                            // before those of the type it is defined by.
                            dims.extend(s.subscripts.iter());
                            let parent = self.classes.get(c).parent;
                            let inner = Mod::from_ast(s.modification.as_ref(), scope, parent, self.diags);
                            m = merge(m, inner, self.diags);
                            match self.lookup(scope, parent, &s.base) {
                                Ok(next) => (r, scope) = next,
                                Err(d) => {
                                    self.diags.push(d);
                                    return (None, m, causality, connector, dims);
                                }
                            }
                        }
                    }
                }
            }
        }
        self.diags.push(Diagnostic::error("E0205", "cyclic short class definitions").at(name.span, "here"));
        (None, m, causality, connector, dims)
    }

    #[allow(clippy::too_many_arguments)]
    fn element(
        &mut self,
        parent: InstId,
        name: String,
        comp: &'a Component,
        target: ClassRef,
        m: Mod<'a>,
        prefixes: Prefixes,
        connector: bool,
        depth: usize,
    ) -> InstId {
        // For messages only: made when one is.
        let path = |nodes: &[Instance<'a>]| child_path(nodes, parent, &name);
        match target {
            ClassRef::Builtin(ty) => {
                let allowed = if ty == Builtin::Real { REAL_ATTRIBUTES } else { OTHER_ATTRIBUTES };
                for item in &m.items {
                    if !allowed.contains(&item.name.name.as_str()) {
                        let mut d = Diagnostic::error(
                            "E0203",
                            format!(
                                "unknown modifier `{}`: `{}` is {} and has no such attribute",
                                item.name.name,
                                path(&self.nodes),
                                eval::article(ty.name())
                            ),
                        )
                        .at(item.name.span, "not an attribute");
                        d = match did_you_mean(&item.name.name, allowed.iter().copied()) {
                            Some(b) => d.hint(format!("did you mean `{b}`?")),
                            None => d.note(format!("attributes of {}: {}", ty.name(), allowed.join(", "))),
                        };
                        self.diags.push(d);
                    }
                }
                let binding = m.binding.clone();
                let attrs = m.items;
                self.push(Instance {
                    name,
                    parent: Some(parent),
                    kind: InstKind::Scalar { ty, attrs, binding },
                    children: Vec::new(),
                    decl: Some(comp),
                    prefixes,
                    connector,
                    protected: comp.protected,
                    span: comp.name.span,
                })
            }
            ClassRef::Class(class) if extends_external_object(self.classes.def(class)).is_some() => {
                // An external object (MSL's tables): an opaque handle that
                // its constructor's external code makes when the model
                // runs. A parameter with no value at compile time; the
                // functions that take it are external too.
                let ty = Builtin::Integer;
                let binding = m.binding.clone();
                let id = self.push(Instance {
                    name,
                    parent: Some(parent),
                    kind: InstKind::Scalar { ty, attrs: Vec::new(), binding },
                    children: Vec::new(),
                    decl: Some(comp),
                    prefixes,
                    connector,
                    protected: comp.protected,
                    span: comp.name.span,
                });
                self.objects.insert(id, class);
                id
            }
            ClassRef::Class(class) => {
                let def = self.classes.def(class);
                let mut kind = InstKind::Model { class, equations: Vec::new(), initial_equations: Vec::new() };
                if let Some(d) = unsupported::class_kind(def, self.classes.full_name(class), comp.type_name.span) {
                    self.unsupported(d);
                    kind = InstKind::Error;
                } else if def.partial {
                    self.diags.push(
                        Diagnostic::error(
                            "E0209",
                            format!("`{}` is partial and cannot be instantiated", self.classes.full_name(class)),
                        )
                        .at(comp.type_name.span, "partial class used as a component type")
                        .hint("use a class that extends it and completes it"),
                    );
                    kind = InstKind::Error;
                } else if def.kind == ClassKind::Package {
                    self.diags.push(
                        Diagnostic::error(
                            "E0206",
                            format!("`{}` is a package, not a component type", self.classes.full_name(class)),
                        )
                        .at(comp.type_name.span, "packages cannot be instantiated"),
                    );
                    kind = InstKind::Error;
                } else if self.ancestor_has_class(parent, class) {
                    self.diags.push(
                        Diagnostic::error("E0210", format!("`{}` contains itself", self.classes.full_name(class)))
                            .at(comp.type_name.span, "recursive component")
                            .hint("a class cannot have a component of its own type, directly or indirectly"),
                    );
                    kind = InstKind::Error;
                } else if depth > MAX_DEPTH {
                    self.diags.push(
                        Diagnostic::error(
                            "E0210",
                            format!("components nested more than {MAX_DEPTH} levels deep at `{}`", path(&self.nodes)),
                        )
                        .at(comp.type_name.span, "nesting limit reached here")
                        .hint("flatten the component hierarchy"),
                    );
                    kind = InstKind::Error;
                }
                if let (Some(b), false, false) =
                    (&m.binding, matches!(kind, InstKind::Error), def.kind == ClassKind::Record)
                {
                    self.diags.push(
                        Diagnostic::error(
                            "E0306",
                            format!(
                                "`{}` is a component of class `{}` and cannot be given a value",
                                path(&self.nodes),
                                self.classes.full_name(class)
                            ),
                        )
                        .at(b.expr.span, "value given here")
                        .hint("modify its parameters instead, e.g. `mass(m = 1)`"),
                    );
                }
                let ok = matches!(kind, InstKind::Model { .. });
                let id = self.push(Instance {
                    name,
                    parent: Some(parent),
                    kind,
                    children: Vec::new(),
                    decl: Some(comp),
                    prefixes,
                    connector,
                    protected: comp.protected,
                    span: comp.name.span,
                });
                if ok {
                    self.elaborate(id, class, m, depth);
                }
                id
            }
        }
    }

    fn ancestor_has_class(&self, mut node: InstId, class: ClassId) -> bool {
        loop {
            if let InstKind::Model { class: c, .. } = self.nodes[node.0 as usize].kind {
                if c == class {
                    return true;
                }
            }
            match self.nodes[node.0 as usize].parent {
                Some(p) => node = p,
                None => return false,
            }
        }
    }

    /// The sizes of a binding's value, for a declared size `:`: its value's
    /// when it is a parameter expression, else what its form says (an
    /// array literal, a matrix, a reference to an array); `None` after
    /// reporting why it cannot be told.
    fn binding_shape(&mut self, b: &modification::Binding<'a>) -> Option<Vec<usize>> {
        let cx = Ctx { classes: self.classes, nodes: &self.nodes };
        let r = self.eval.eval_binding(cx, b);
        match r {
            Ok(v) => {
                let shape = crate::function::interp::shape(&v);
                // An empty array's value has no inner sizes (`fill(0.0, 0,
                // 2)` is `{}`): the expression may say them.
                if shape.contains(&0) {
                    let indices = b.select.iter().filter(|x| matches!(x, modification::Step::Index(_))).count();
                    let written = eval::shape_of(cx, &mut self.eval, b.expr, b.scope)
                        .map(|s| s[indices.min(s.len())..].to_vec())
                        .filter(|s| s.len() > shape.len());
                    return written.or(Some(shape));
                }
                Some(shape)
            }
            Err(EvalError::NotParameter { .. }) => {
                let shape = eval::shape_of(cx, &mut self.eval, b.expr, b.scope).map(|s| {
                    let indices = b.select.iter().filter(|x| matches!(x, modification::Step::Index(_))).count();
                    s[indices.min(s.len())..].to_vec()
                });
                if shape.is_none() {
                    self.diags.push(
                        Diagnostic::error("E0305", "the size `:` cannot be told from this binding")
                            .at(b.expr.span, "binding of an array declared with `:`")
                            .hint("give the size as an Integer parameter expression"),
                    );
                }
                shape
            }
            Err(EvalError::Diag(d)) => {
                self.diags.push(d);
                None
            }
            Err(EvalError::Silent) => None,
            Err(EvalError::External { function, span }) => {
                self.diags.push(EvalError::external_needed(&function, span));
                None
            }
        }
    }

    fn eval_integer(&mut self, e: &Expr, scope: InstId) -> Option<i64> {
        let r = self.eval.eval(Ctx { classes: self.classes, nodes: &self.nodes }, e, scope, &[]);
        match r {
            Ok(Value::Int(n)) => Some(n),
            Ok(Value::Real(x)) if x.fract() == 0.0 && x.abs() < 1e15 => Some(x as i64),
            Ok(v) => {
                self.diags.push(
                    Diagnostic::error("E0306", format!("array size must be an Integer, found {}", v.type_name()))
                        .at(e.span, "not an Integer"),
                );
                None
            }
            Err(EvalError::Diag(d)) => {
                self.diags.push(d);
                None
            }
            Err(EvalError::Silent) => None,
            Err(EvalError::External { function, span }) => {
                self.diags.push(EvalError::external_needed(&function, span));
                None
            }
            Err(EvalError::NotParameter { name, span }) => {
                self.diags.push(
                    Diagnostic::error("E0305", "array size must be a parameter expression")
                        .at(e.span, "size depends on a variable")
                        .also(span, format!("`{name}` is not a parameter"))
                        .hint("declare the size with `parameter Integer`"),
                );
                None
            }
        }
    }
}

/// The element `i` of array `name`: `x` → `x[i]`, `x[1]` → `x[1,i]`.
fn indexed(name: &str, i: usize) -> String {
    match name.strip_suffix(']') {
        Some(open) => format!("{open},{i}]"),
        None => format!("{name}[{i}]"),
    }
}

/// What every element of one declared array shares.
struct ArrayShape<'a> {
    comp: &'a Component,
    target: ClassRef,
    prefixes: Prefixes,
    connector: bool,
    depth: usize,
}

/// Reorders the arrays (priority 2, after scalars and components) so that
/// an array whose sizes depend on another array (`y[nout]` with `nout =
/// size(columns, 1)`, `columns[:] = ...`) comes after it; otherwise keeps
/// declaration order. A cycle keeps declaration order (its error comes
/// from evaluation).
fn arrays_in_dependency_order(order: Vec<(u8, usize)>, decls: &[(usize, Collected<'_>)]) -> Vec<(u8, usize)> {
    let by_name: std::collections::HashMap<&str, usize> =
        decls.iter().map(|(i, c)| (c.comp.name.name.as_str(), *i)).collect();
    let decl = |i: usize| &decls.iter().find(|(k, _)| *k == i).expect("a declaration").1;
    // The sibling names an array's sizes depend on, through the bindings
    // of the scalars they name.
    let depends = |i: usize| -> Vec<usize> {
        let c = decl(i);
        let mut names = Vec::new();
        for s in c.comp.subscripts.iter().chain(c.comp.type_subscripts.iter()) {
            match s {
                Subscript::Expr(e) => referenced_names(e, &mut names),
                Subscript::Colon(_) => {
                    if let Some(b) = &c.m.binding {
                        referenced_names(b.expr, &mut names);
                    }
                }
            }
        }
        let mut seen = std::collections::HashSet::new();
        let mut out = Vec::new();
        while let Some(n) = names.pop() {
            let Some(&k) = by_name.get(n.as_str()) else { continue };
            if !seen.insert(k) || k == i {
                continue;
            }
            let d = decl(k);
            if d.comp.subscripts.is_empty() && d.comp.type_subscripts.is_empty() {
                if let Some(b) = &d.m.binding {
                    referenced_names(b.expr, &mut names);
                }
            } else {
                out.push(k);
            }
        }
        out
    };
    let (first, arrays): (Vec<_>, Vec<_>) = order.into_iter().partition(|(p, _)| *p < 2);
    let mut out = first;
    let mut placed = std::collections::HashSet::new();
    let mut visiting = std::collections::HashSet::new();
    fn visit(
        i: usize,
        depends: &dyn Fn(usize) -> Vec<usize>,
        is_array: &dyn Fn(usize) -> bool,
        placed: &mut std::collections::HashSet<usize>,
        visiting: &mut std::collections::HashSet<usize>,
        out: &mut Vec<(u8, usize)>,
    ) {
        if placed.contains(&i) || !visiting.insert(i) {
            return;
        }
        for d in depends(i) {
            if is_array(d) {
                visit(d, depends, is_array, placed, visiting, out);
            }
        }
        visiting.remove(&i);
        if placed.insert(i) {
            out.push((2, i));
        }
    }
    let array_set: std::collections::HashSet<usize> = arrays.iter().map(|(_, i)| *i).collect();
    let is_array = |i: usize| array_set.contains(&i);
    for (_, i) in arrays {
        visit(i, &depends, &is_array, &mut placed, &mut visiting, &mut out);
    }
    out
}

/// The first names of the component references in `e`.
fn referenced_names(e: &Expr, out: &mut Vec<String>) {
    match &e.kind {
        ExprKind::Ref(cref) => {
            out.push(cref.parts[0].ident.name.clone());
            for p in &cref.parts {
                for s in &p.subscripts {
                    if let Subscript::Expr(x) = s {
                        referenced_names(x, out);
                    }
                }
            }
        }
        ExprKind::Call { args, named, .. } => {
            args.iter().for_each(|a| referenced_names(a, out));
            named.iter().for_each(|(_, a)| referenced_names(a, out));
        }
        ExprKind::Unary { operand, .. } => referenced_names(operand, out),
        ExprKind::Binary { lhs, rhs, .. } => {
            referenced_names(lhs, out);
            referenced_names(rhs, out);
        }
        ExprKind::If { branches, otherwise } => {
            for (c, v) in branches {
                referenced_names(c, out);
                referenced_names(v, out);
            }
            referenced_names(otherwise, out);
        }
        ExprKind::Array(items) => items.iter().for_each(|a| referenced_names(a, out)),
        ExprKind::Matrix(rows) => rows.iter().flatten().for_each(|a| referenced_names(a, out)),
        ExprKind::Range { start, step, stop } => {
            referenced_names(start, out);
            if let Some(s) = step {
                referenced_names(s, out);
            }
            referenced_names(stop, out);
        }
        ExprKind::Comprehension { body, indices } => {
            referenced_names(body, out);
            indices.iter().filter_map(|(_, r)| r.as_ref()).for_each(|r| referenced_names(r, out));
        }
        ExprKind::Index { base, .. } => referenced_names(base, out),
        _ => {}
    }
}
