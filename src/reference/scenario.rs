//! `docs/reference/scenario.md` from the scenario schema: the serde types of
//! `contract/src/scenario/`, walked from `Scenario` as serde reads them (tables, arrays of
//! tables, kinds of a table, string choices), each field with its type, unit (the field name's
//! suffix, or the doc comment's), default (serde's, evaluated from the source), range and meaning
//! (the doc comment's).

use std::collections::{BTreeMap, BTreeSet};

use super::rust::{self, Items, Serde};

/// The scenario's types as a reader of the file meets them.
#[derive(Clone)]
enum Ty {
    Scalar(&'static str),
    Array(Box<Ty>, String),
    Option(Box<Ty>),
    Vec(Box<Ty>),
    Map(Box<Ty>),
    /// A struct or enum of the schema, with its generic arguments.
    Named(String, Vec<syn::Type>),
    Other(String),
}

struct Walk<'a> {
    items: &'a Items,
    /// What the validator checks, as (the end of a field's dotted path, the range).
    checks: Vec<(String, &'static str)>,
    /// The sections written so far, in order: (heading, body).
    sections: Vec<(String, String)>,
    /// A type (with its arguments) already written: the path it was written at.
    seen: BTreeMap<String, String>,
    /// Fields without a meaning (their doc comment is missing), as `path`.
    undocumented: BTreeSet<String>,
}

/// The reference, and the fields that have no doc comment.
pub fn generate() -> (String, Vec<String>) {
    let files = rust::parse_dir("contract/src/scenario");
    let items = Items::of(&files);
    let checks = validator_checks(&files);
    let mut w = Walk { items: &items, checks, sections: vec![], seen: BTreeMap::new(), undocumented: BTreeSet::new() };
    w.table("", "Scenario", &BTreeMap::new(), false);
    let mut out = String::new();
    out.push_str(HEADER);
    out.push_str("\n## Tables\n\n");
    for (heading, _) in &w.sections {
        out.push_str(&format!("- [{heading}](#{})\n", anchor(heading)));
    }
    for (heading, body) in &w.sections {
        out.push_str(&format!("\n## {heading}\n\n{body}"));
    }
    (out, w.undocumented.into_iter().collect())
}

const HEADER: &str = "# Scenario file reference

<!-- Generated from the serde types of contract/src/scenario/ by src/reference/scenario.rs:
     do not edit; rewrite with `RIG_WRITE_DOCS=1 cargo test -p rig --lib reference`. -->

A scenario is one TOML file that describes one run (`scenarios/` has one per gain table of the
thesis; `rig check FILE` validates one). Unknown keys are errors, with the closest valid name.
Every table and field below, in the order serde reads them: its type, unit, default (`required`
when there is none), allowed range (what validation checks; more checks that span fields are in
`rig check`'s messages) and meaning. Units are in the field names (`_s` seconds, `_hz` hertz,
`_rad` radians, `_deg` degrees, `_m_s` m/s, `_rpm` rotor RPM); a field without a unit is a
count, a switch, a name or a ratio. A table whose type is one of several kinds names the kind as
its only key (`[attitude.law.ch7]`).
";

/// GitHub's anchor of a heading: lower case, spaces to dashes, punctuation dropped.
fn anchor(heading: &str) -> String {
    heading
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() { key.to_string() } else { format!("{path}.{key}") }
}

impl Walk<'_> {
    fn ty(&self, t: &syn::Type, subst: &BTreeMap<String, syn::Type>) -> Ty {
        match t {
            syn::Type::Array(a) => {
                let len = self.items.eval(&a.len).map_or(rust::text(&a.len), |n| n.to_string());
                Ty::Array(Box::new(self.ty(&a.elem, subst)), len)
            }
            syn::Type::Path(p) => {
                let Some(last) = p.path.segments.last() else { return Ty::Other(rust::text(t)) };
                let name = last.ident.to_string();
                let args: Vec<syn::Type> = match &last.arguments {
                    syn::PathArguments::AngleBracketed(a) => a
                        .args
                        .iter()
                        .filter_map(|g| match g {
                            syn::GenericArgument::Type(t) => Some(t.clone()),
                            _ => None,
                        })
                        .collect(),
                    _ => vec![],
                };
                if let Some(bound) = subst.get(&name) {
                    return self.ty(bound, &BTreeMap::new());
                }
                let full = rust::text(&p.path);
                match name.as_str() {
                    "f64" | "f32" => Ty::Scalar("number"),
                    "u8" | "u16" | "u32" | "u64" | "usize" | "i32" | "i64" => Ty::Scalar("integer"),
                    "bool" => Ty::Scalar("boolean"),
                    "String" | "PathBuf" => Ty::Scalar("string"),
                    "Value" if full.contains("toml") => Ty::Scalar("any TOML value"),
                    "Table" if full.contains("toml") => Ty::Scalar("table of any keys"),
                    "Option" => Ty::Option(Box::new(self.ty(&args[0], subst))),
                    "Vec" => Ty::Vec(Box::new(self.ty(&args[0], subst))),
                    "BTreeMap" | "HashMap" => Ty::Map(Box::new(self.ty(&args[1], subst))),
                    "Box" => self.ty(&args[0], subst),
                    _ if self.items.structs.contains_key(&name) || self.items.enums.contains_key(&name) => {
                        let args = args.iter().map(|a| self.resolve(a, subst)).collect();
                        Ty::Named(name, args)
                    }
                    _ => Ty::Other(full),
                }
            }
            _ => Ty::Other(rust::text(t)),
        }
    }

    /// A generic argument with the enclosing substitution applied (`AxisGains<G>` inside a
    /// generic).
    fn resolve(&self, t: &syn::Type, subst: &BTreeMap<String, syn::Type>) -> syn::Type {
        if let syn::Type::Path(p) = t
            && p.path.segments.len() == 1
            && let Some(b) = subst.get(&p.path.segments[0].ident.to_string())
        {
            return b.clone();
        }
        t.clone()
    }

    fn substitution(&self, generics: &syn::Generics, args: &[syn::Type]) -> BTreeMap<String, syn::Type> {
        generics.type_params().map(|p| p.ident.to_string()).zip(args.iter().cloned()).collect()
    }

    fn key_of(name: &str, args: &[syn::Type]) -> String {
        format!("{name}<{}>", args.iter().map(rust::text).collect::<Vec<_>>().join(","))
    }

    /// The range the validator checks for the field at `path`: the check whose path is the
    /// longest end of it.
    fn checked(&self, path: &str) -> Option<String> {
        self.checks
            .iter()
            .filter(|(end, _)| path == end || path.ends_with(&format!(".{end}")))
            .max_by_key(|(end, _)| end.len())
            .map(|(_, r)| r.to_string())
    }

    fn type_doc(&self, name: &str) -> String {
        let attrs = match (self.items.structs.get(name), self.items.enums.get(name)) {
            (Some(s), _) => &s.attrs,
            (_, Some(e)) => &e.attrs,
            _ => return String::new(),
        };
        rust::first_paragraph(&rust::docs(attrs))
    }

    /// The type column of a field, writing the sections it leads to.
    fn describe(&mut self, path: &str, ty: &Ty) -> String {
        match ty {
            Ty::Scalar(s) => s.to_string(),
            Ty::Other(s) => format!("`{s}`"),
            Ty::Array(e, n) => format!("array of {n} {}", plural(&self.describe(path, e))),
            Ty::Option(t) => self.describe(path, t),
            Ty::Vec(t) => match &**t {
                Ty::Named(n, a) if self.items.structs.contains_key(n) => {
                    let h = format!("[[{path}]]");
                    self.named(&h, path, n, a, true);
                    format!("array of tables, see `{h}`")
                }
                other => format!("array of {}", plural(&self.describe(path, other))),
            },
            Ty::Map(t) => format!("table of names to {}", self.describe(&format!("{path}.<name>"), t)),
            Ty::Named(n, a) => {
                if let Some(e) = self.items.enums.get(n)
                    && e.variants.iter().all(|v| matches!(v.fields, syn::Fields::Unit))
                {
                    let rename = Serde::of(&e.attrs).values.get("rename_all").cloned();
                    let names: Vec<String> = e
                        .variants
                        .iter()
                        .map(|v| format!("`\"{}\"`", rust::renamed(&v.ident.to_string(), rename.as_deref())))
                        .collect();
                    return format!("one of {}", names.join(", "));
                }
                let h = format!("[{path}]");
                let at = self.named(&h, path, n, a, false);
                if at == h { format!("table, see `{h}`") } else { format!("table, as `{at}`") }
            }
        }
    }

    /// Writes the section of a struct or enum with data at `path` (once per type); the heading it
    /// is written under.
    fn named(&mut self, heading: &str, path: &str, name: &str, args: &[syn::Type], array: bool) -> String {
        let key = Self::key_of(name, args);
        if let Some(at) = self.seen.get(&key) {
            return at.clone();
        }
        self.seen.insert(key, heading.to_string());
        if let Some(s) = self.items.structs.get(name).cloned() {
            let subst = self.substitution(&s.generics, args);
            self.table_of(heading, path, &s, &subst, array);
        } else if let Some(e) = self.items.enums.get(name).cloned() {
            let subst = self.substitution(&e.generics, args);
            self.kinds(heading, path, &e, &subst);
        }
        heading.to_string()
    }

    fn table(&mut self, path: &str, name: &str, subst: &BTreeMap<String, syn::Type>, array: bool) {
        let s = self.items.structs.get(name).cloned().expect("the scenario's root struct");
        self.table_of("The top of the file", path, &s, subst, array);
    }

    fn table_of(
        &mut self,
        heading: &str,
        path: &str,
        s: &syn::ItemStruct,
        subst: &BTreeMap<String, syn::Type>,
        array: bool,
    ) {
        let index = self.sections.len();
        let title = if path.is_empty() { heading.to_string() } else { format!("`{heading}`") };
        self.sections.push((title, String::new()));
        let serde = Serde::of(&s.attrs);
        let mut body = String::new();
        let doc = rust::first_paragraph(&rust::docs(&s.attrs));
        if !doc.is_empty() {
            body.push_str(&format!("{doc}\n\n"));
        }
        if array {
            body.push_str("Written once per item (`[[...]]`, as many as wanted).\n\n");
        }
        if serde.has("default") {
            body.push_str("Every field may be left out (the table has defaults).\n\n");
        }
        body.push_str("| key | type | unit | default | range | meaning |\n| --- | --- | --- | --- | --- | --- |\n");
        let fields: Vec<syn::Field> = s.fields.iter().cloned().collect();
        let rules = self.items.gain_rules.get(&s.ident.to_string()).cloned().unwrap_or_default();
        for f in fields {
            let Some(ident) = &f.ident else { continue };
            let fserde = Serde::of(&f.attrs);
            if fserde.has("skip") || fserde.has("skip_deserializing") {
                continue;
            }
            let key = fserde.values.get("rename").cloned().unwrap_or_else(|| ident.to_string());
            let fpath = join(path, &key);
            let ty = self.ty(&f.ty, subst);
            let doc = rust::docs(&f.attrs);
            let mut meaning = rust::first_paragraph(&doc);
            // A table without a doc of its own says what its type's doc says.
            if meaning.is_empty() {
                let inner = if let Ty::Option(t) | Ty::Vec(t) = &ty { &**t } else { &ty };
                if let Ty::Named(n, _) = inner {
                    meaning = self.type_doc(n);
                }
            }
            if meaning.is_empty() {
                self.undocumented.insert(fpath.clone());
            }
            let type_cell = self.describe(&fpath, &ty);
            let default = self.default_of(&fserde, serde.has("default"), &ty, &meaning);
            body.push_str(&format!(
                "| `{key}` | {} | {} | {} | {} | {} |\n",
                rust::cell(&type_cell),
                rust::cell(&if is_table(&ty) { String::new() } else { unit(&key, &meaning) }),
                rust::cell(&default),
                rust::cell(&match rules.get(&key).map(String::as_str) {
                    // What the gain set's declaration checks, else what its doc says.
                    Some("Positive") => "> 0".to_string(),
                    Some("NonNegative") => ">= 0".to_string(),
                    Some("Finite") => "finite".to_string(),
                    _ => {
                        let said = range(&meaning);
                        if said.is_empty() && !is_table(&ty) { self.checked(&fpath).unwrap_or_default() } else { said }
                    }
                }),
                rust::cell(&meaning),
            ));
        }
        self.sections[index].1 = body;
    }

    /// An enum with data: each kind is a key of the table (`[plant.quadrotor]`), or for an
    /// untagged enum, each form is the table itself.
    fn kinds(&mut self, heading: &str, path: &str, e: &syn::ItemEnum, subst: &BTreeMap<String, syn::Type>) {
        let index = self.sections.len();
        self.sections.push((format!("`{heading}`"), String::new()));
        let serde = Serde::of(&e.attrs);
        let rename = serde.values.get("rename_all").cloned();
        let untagged = serde.has("untagged");
        let mut body = String::new();
        let doc = rust::first_paragraph(&rust::docs(&e.attrs));
        if !doc.is_empty() {
            body.push_str(&format!("{doc}\n\n"));
        }
        body.push_str(if untagged {
            "One of these forms (the first that fits):\n\n| form | type | meaning |\n| --- | --- | --- |\n"
        } else {
            "Exactly one of these keys, naming the kind:\n\n| kind | type | meaning |\n| --- | --- | --- |\n"
        });
        for v in &e.variants {
            let kind = rust::renamed(&v.ident.to_string(), rename.as_deref());
            let vpath = if untagged { path.to_string() } else { join(path, &kind) };
            let doc = rust::first_paragraph(&rust::docs(&v.attrs));
            let type_cell = match &v.fields {
                syn::Fields::Unit => "empty table".to_string(),
                syn::Fields::Unnamed(u) => {
                    let ty = self.ty(&u.unnamed[0].ty, subst);
                    match &ty {
                        // A form at the same path as its enum: its own heading.
                        Ty::Named(n, a) if untagged => {
                            let h = format!("[{vpath}] as {kind}");
                            let at = self.named(&h, &vpath, n, a, false);
                            format!("table, see `{at}`")
                        }
                        _ => self.describe(&vpath, &ty),
                    }
                }
                syn::Fields::Named(_) => {
                    let h = format!("[{vpath}]");
                    let s = syn::ItemStruct {
                        attrs: v.attrs.clone(),
                        vis: syn::Visibility::Inherited,
                        struct_token: Default::default(),
                        ident: v.ident.clone(),
                        generics: e.generics.clone(),
                        fields: v.fields.clone(),
                        semi_token: None,
                    };
                    self.table_of(&h, &vpath, &s, subst, false);
                    format!("table, see `{h}`")
                }
            };
            body.push_str(&format!("| `{kind}` | {} | {} |\n", rust::cell(&type_cell), rust::cell(&doc)));
        }
        self.sections[index].1 = body;
    }

    /// What a field is when left out: serde's default, evaluated from the source where it is a
    /// literal, else what the doc comment says.
    fn default_of(&self, f: &Serde, table_default: bool, ty: &Ty, meaning: &str) -> String {
        if let Some(func) = f.values.get("default") {
            let name = func.rsplit("::").next().unwrap_or(func);
            if let Some(v) = self.items.fns.get(name).and_then(literal_body) {
                return format!("`{v}`");
            }
            return said_default(meaning).unwrap_or_else(|| format!("`{name}()`"));
        }
        if f.has("default") || table_default {
            return match ty {
                Ty::Option(_) => "absent".to_string(),
                Ty::Scalar("boolean") => "`false`".to_string(),
                Ty::Scalar("number") => "`0.0`".to_string(),
                Ty::Scalar("integer") => "`0`".to_string(),
                Ty::Scalar("string") => "`\"\"`".to_string(),
                Ty::Vec(_) => "none".to_string(),
                Ty::Array(..) => "zeros".to_string(),
                Ty::Map(_) | Ty::Scalar("table of any keys") => "empty".to_string(),
                Ty::Named(n, _) => match self.items.enums.get(n) {
                    Some(e) => e
                        .variants
                        .iter()
                        .find(|v| rust::is_default_variant(&v.attrs))
                        .map(|v| {
                            let rename = Serde::of(&e.attrs).values.get("rename_all").cloned();
                            format!("`\"{}\"`", rust::renamed(&v.ident.to_string(), rename.as_deref()))
                        })
                        .or_else(|| said_default(meaning))
                        .unwrap_or_else(|| "the type's default".to_string()),
                    None => "the table's defaults".to_string(),
                },
                _ => said_default(meaning).unwrap_or_else(|| "the type's default".to_string()),
            };
        }
        match ty {
            Ty::Option(_) => "absent".to_string(),
            _ => "required".to_string(),
        }
    }
}

/// Whether a field holds a table or a choice of words (a unit belongs to a table's fields).
fn is_table(ty: &Ty) -> bool {
    match ty {
        Ty::Option(t) => is_table(t),
        Ty::Named(..) => true,
        _ => false,
    }
}

/// `1000` from `fn f() -> u32 { 1000 }`: a body of one literal (or negated literal, or `true`).
fn literal_body(f: &syn::ItemFn) -> Option<String> {
    let [syn::Stmt::Expr(e, None)] = f.block.stmts.as_slice() else { return None };
    match e {
        syn::Expr::Lit(_) | syn::Expr::Unary(_) | syn::Expr::Array(_) => Some(rust::text(e)),
        _ => None,
    }
}

/// The default a doc comment states: `(default 80)`, `; default 0.01)`.
fn said_default(doc: &str) -> Option<String> {
    let at = doc.find("default ")?;
    let rest = &doc[at + "default ".len()..];
    let end = rest.find([')', ';']).unwrap_or(rest.len());
    let v = rest[..end].trim().trim_end_matches('.');
    (!v.is_empty() && v.len() < 40).then(|| v.to_string())
}

fn plural(s: &str) -> String {
    match s {
        "number" => "numbers".into(),
        "integer" => "integers".into(),
        "boolean" => "booleans".into(),
        "string" => "strings".into(),
        other => other.to_string(),
    }
}

/// The unit a field name ends with (the schema's convention), else the one its doc comment
/// gives after a comma (`Mass, kg (> 0)`) or first (`Hz (default 1000)`).
pub fn unit(key: &str, doc: &str) -> String {
    const SUFFIXES: &[(&str, &str)] = &[
        ("_n_per_rpm2", "N/RPM²"),
        ("_nm_per_rpm2", "N m/RPM²"),
        ("_m_s2_per_sqrt_s", "m/s²/√s"),
        ("_rad_s_per_sqrt_s", "rad/s/√s"),
        ("_m_per_sqrt_s", "m/√s"),
        ("_kg_m2", "kg m²"),
        ("_n_s_m", "N s/m"),
        ("_m_s2", "m/s²"),
        ("_rad_s", "rad/s"),
        ("_m_s", "m/s"),
        ("_kib", "KiB"),
        ("_mah", "mAh"),
        ("_ohm", "Ω"),
        ("_wh", "Wh"),
        ("_v", "V"),
        ("_w", "W"),
        ("_ms", "ms"),
        ("_us", "µs"),
        ("_ns", "ns"),
        ("_hz", "Hz"),
        ("_kg", "kg"),
        ("_rad", "rad"),
        ("_deg", "deg"),
        ("_rpm", "RPM"),
        ("_pct", "%"),
        ("_s", "s"),
        ("_m", "m"),
    ];
    let named = format!("_{key}");
    if let Some((_, u)) = SUFFIXES.iter().find(|(s, _)| named.ends_with(s)) {
        return u.to_string();
    }
    const UNITS: &[&str] =
        &["Hz", "s", "ms", "µs", "us", "ns", "m", "m/s", "m/s^2", "rad", "rad/s", "deg", "RPM", "kg", "N", "N m", "%"];
    for u in UNITS {
        for pat in [format!(", {u} ("), format!(", {u}."), format!(", {u};"), format!(", {u},")] {
            if doc.contains(&pat) || doc.ends_with(&format!(", {u}")) {
                return u.to_string();
            }
        }
        if doc.starts_with(&format!("{u} (")) || doc.starts_with(&format!("{u}.")) || doc.starts_with(&format!("{u},"))
        {
            return u.to_string();
        }
    }
    String::new()
}

/// The allowed range a doc comment states in parentheses: `(> 0)`, `(>= 0; default 0.01)`,
/// `(within (0, 90))`, `(0 to 1)`.
pub fn range(doc: &str) -> String {
    let mut found = vec![];
    let mut depth = 0usize;
    let mut start = 0;
    for (i, c) in doc.char_indices() {
        match c {
            '(' => {
                if depth == 0 {
                    start = i + 1;
                }
                depth += 1;
            }
            ')' if depth > 0 => {
                depth -= 1;
                if depth == 0 {
                    for part in doc[start..i].split(';') {
                        let p = part.trim();
                        let is_range =
                            [">", "<", "≥", "≤", "within (", "within [", "at most", "at least", "in [", "in ("]
                                .iter()
                                .any(|m| p.starts_with(m))
                                || (p.contains(" to ") && p.chars().next().is_some_and(|c| c.is_ascii_digit()));
                        if is_range {
                            found.push(p.to_string());
                        }
                    }
                }
            }
            _ => {}
        }
    }
    found.join("; ")
}

/// The validator's one-field checks in the scenario's source (`v.positive(x, "limits.max_tilt_deg")`,
/// `v.non_negative(*a, &format!("{p}.varying.noise.amplitude"))`): the path's literal end after
/// its last `{...}`, and the range the check enforces.
fn validator_checks(files: &[(std::path::PathBuf, syn::File)]) -> Vec<(String, &'static str)> {
    const CHECKS: [(&str, &str); 7] = [
        ("v.positive(", "> 0"),
        ("v.positive_all(", "each > 0"),
        ("v.non_negative(", ">= 0"),
        ("v.non_negative_all(", "each >= 0"),
        ("v.finite(", "finite"),
        ("v.finite_all(", "each finite"),
        ("v.is_clean(", "no control characters"),
    ];
    let mut out = vec![];
    for (path, _) in files {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        for (call, rule) in CHECKS {
            for (at, _) in text.match_indices(call) {
                // The call's arguments, to its closing parenthesis.
                let args = &text[at + call.len()..];
                let mut depth = 1;
                let end = args
                    .char_indices()
                    .find(|&(_, c)| {
                        depth += match c {
                            '(' => 1,
                            ')' => -1,
                            _ => 0,
                        };
                        depth == 0
                    })
                    .map_or(args.len(), |(i, _)| i);
                let Some(literal) = args[..end].split('"').rev().nth(1) else { continue };
                let tail = literal.rsplit('}').next().unwrap_or(literal).trim_start_matches('.');
                if !tail.is_empty() && !tail.contains(' ') {
                    out.push((tail.to_string(), rule));
                }
            }
        }
    }
    out
}
