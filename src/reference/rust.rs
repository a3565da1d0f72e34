//! The workspace's own sources, parsed (syn): the doc comments, serde attributes and field types
//! the references are generated from, so that a field added to a type is documented at once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use quote::ToTokens;

/// The repository's root (where the workspace's `Cargo.toml` is).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file under `dir` (relative to the root), parsed, in path order.
pub fn parse_dir(dir: &str) -> Vec<(PathBuf, syn::File)> {
    let mut paths = vec![];
    let mut stack = vec![root().join(dir)];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("cannot list {}: {e}", d.display())).flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                paths.push(p);
            }
        }
    }
    paths.sort();
    paths.into_iter().map(|p| (p.clone(), parse_file(&p))).collect()
}

pub fn parse_file(p: &Path) -> syn::File {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()));
    syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: not Rust syn parses: {e}", p.display()))
}

/// The items of `files` by name: structs, enums, functions and constants (nested modules
/// included, a name defined twice keeps its first).
#[derive(Default)]
pub struct Items {
    pub structs: BTreeMap<String, syn::ItemStruct>,
    pub enums: BTreeMap<String, syn::ItemEnum>,
    pub fns: BTreeMap<String, syn::ItemFn>,
    /// Constants, with the module path they sit in (`control::START` is `("control", item)`).
    pub consts: Vec<(String, syn::ItemConst)>,
    /// The rules a gain set declares for its fields (`gain_fields![kp: Finite, ...]` in its
    /// `DeclaredGains` impl): type name, then field to rule.
    pub gain_rules: BTreeMap<String, BTreeMap<String, String>>,
}

impl Items {
    pub fn of(files: &[(PathBuf, syn::File)]) -> Self {
        let mut items = Self::default();
        for (_, f) in files {
            items.add(&f.items, "");
        }
        items
    }

    fn add(&mut self, list: &[syn::Item], module: &str) {
        for item in list {
            match item {
                syn::Item::Struct(s) => {
                    self.structs.entry(s.ident.to_string()).or_insert_with(|| s.clone());
                }
                syn::Item::Enum(e) => {
                    self.enums.entry(e.ident.to_string()).or_insert_with(|| e.clone());
                }
                syn::Item::Fn(f) => {
                    self.fns.entry(f.sig.ident.to_string()).or_insert_with(|| f.clone());
                }
                syn::Item::Const(c) => self.consts.push((module.to_string(), c.clone())),
                syn::Item::Impl(i)
                    if i.trait_
                        .as_ref()
                        .is_some_and(|(_, t, _)| t.segments.last().is_some_and(|s| s.ident == "DeclaredGains")) =>
                {
                    let ty = text(&i.self_ty);
                    for item in &i.items {
                        if let syn::ImplItem::Const(c) = item
                            && c.ident == "FIELDS"
                            && let syn::Expr::Macro(m) = &c.expr
                        {
                            // `a: Positive, k: NonNegative`: pairs of words around colons.
                            let tokens = m.mac.tokens.to_string();
                            let rules = tokens
                                .split(',')
                                .filter_map(|pair| pair.split_once(':'))
                                .map(|(f, r)| (f.trim().to_string(), r.trim().to_string()))
                                .collect();
                            self.gain_rules.insert(ty.clone(), rules);
                        }
                    }
                }
                syn::Item::Mod(m) if !is_cfg_test(&m.attrs) => {
                    if let Some((_, inner)) = &m.content {
                        let path =
                            if module.is_empty() { m.ident.to_string() } else { format!("{module}::{}", m.ident) };
                        self.add(inner, &path);
                    }
                }
                _ => {}
            }
        }
    }

    /// The value of an integer constant expression: literals, `<<`, `*`, `+`, and the names of
    /// other constants.
    pub fn eval(&self, e: &syn::Expr) -> Option<u128> {
        match e {
            syn::Expr::Lit(l) => match &l.lit {
                syn::Lit::Int(i) => i.base10_parse().ok(),
                _ => None,
            },
            syn::Expr::Paren(p) => self.eval(&p.expr),
            syn::Expr::Binary(b) => {
                let (l, r) = (self.eval(&b.left)?, self.eval(&b.right)?);
                match b.op {
                    syn::BinOp::Shl(_) => Some(l << r),
                    syn::BinOp::Mul(_) => Some(l * r),
                    syn::BinOp::Add(_) => Some(l + r),
                    syn::BinOp::Sub(_) => l.checked_sub(r),
                    _ => None,
                }
            }
            syn::Expr::Path(p) if text(&p.path) == "u64::MAX" => Some(u64::MAX.into()),
            syn::Expr::Path(p) => {
                let name = p.path.segments.last()?.ident.to_string();
                let (_, c) = self.consts.iter().find(|(_, c)| c.ident == name)?;
                self.eval(&c.expr)
            }
            _ => None,
        }
    }
}

fn is_cfg_test(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| a.path().is_ident("cfg") && a.to_token_stream().to_string().contains("test"))
}

/// The doc comment, its lines joined by spaces, paragraphs by a blank line; Rust links
/// (`` [`X`] ``) as plain code.
pub fn docs(attrs: &[syn::Attribute]) -> String {
    let mut lines = vec![];
    for a in attrs {
        if let syn::Meta::NameValue(nv) = &a.meta
            && nv.path.is_ident("doc")
            && let syn::Expr::Lit(syn::ExprLit { lit: syn::Lit::Str(s), .. }) = &nv.value
        {
            lines.push(s.value().trim().to_string());
        }
    }
    let text = lines.join("\n");
    let paragraphs: Vec<String> =
        text.split("\n\n").map(|p| p.split('\n').collect::<Vec<_>>().join(" ").trim().to_string()).collect();
    plain(&paragraphs.join("\n\n"))
}

/// The first paragraph of a doc comment.
pub fn first_paragraph(doc: &str) -> String {
    doc.split("\n\n").next().unwrap_or("").to_string()
}

/// Rust doc links as code: `` [`Foo`] `` becomes `` `Foo` ``; `|` escaped for a table cell.
pub fn plain(s: &str) -> String {
    let mut out = s.replace("[`", "`").replace("`]", "`");
    // `[text](link)` inside docs: keep the text.
    while let Some(start) = out.find("`(") {
        let Some(end) = out[start..].find(')') else { break };
        if out[start + 2..start + end].contains(char::is_whitespace) {
            break;
        }
        out.replace_range(start + 1..start + end + 1, "");
    }
    out
}

/// A table cell: no newlines, `|` escaped.
pub fn cell(s: &str) -> String {
    s.replace('\n', " ").replace('|', "\\|")
}

/// What `#[serde(...)]` says: its words (`deny_unknown_fields`, `default`, `untagged`) and
/// values (`rename_all = "snake_case"`, `default = "f"`).
#[derive(Default, Debug)]
pub struct Serde {
    pub words: Vec<String>,
    pub values: BTreeMap<String, String>,
}

impl Serde {
    pub fn of(attrs: &[syn::Attribute]) -> Self {
        let mut s = Self::default();
        for a in attrs.iter().filter(|a| a.path().is_ident("serde")) {
            let _ = a.parse_nested_meta(|m| {
                let name = m.path.to_token_stream().to_string();
                if m.input.peek(syn::Token![=]) {
                    let v: syn::LitStr = m.value()?.parse()?;
                    s.values.insert(name, v.value());
                } else {
                    s.words.push(name);
                }
                Ok(())
            });
        }
        s
    }

    pub fn has(&self, word: &str) -> bool {
        self.words.iter().any(|w| w == word)
    }
}

/// Whether an attribute list has `#[default]` (an enum's default variant).
pub fn is_default_variant(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| a.path().is_ident("default"))
}

/// A variant or field name as serde spells it under `rename_all`.
pub fn renamed(name: &str, rename_all: Option<&str>) -> String {
    match rename_all {
        Some("snake_case") => {
            let mut out = String::new();
            for (i, c) in name.chars().enumerate() {
                if c.is_uppercase() {
                    if i > 0 {
                        out.push('_');
                    }
                    out.extend(c.to_lowercase());
                } else {
                    out.push(c);
                }
            }
            out
        }
        Some("lowercase") => name.to_lowercase(),
        _ => name.to_string(),
    }
}

/// Tokens as text, the way a person writes them (`[f64; 3]`, `Option<u64>`).
pub fn text(t: &impl ToTokens) -> String {
    let s = t.to_token_stream().to_string();
    s.replace(" < ", "<")
        .replace("< ", "<")
        .replace(" >", ">")
        .replace(" ;", ";")
        .replace(" ,", ",")
        .replace("[ ", "[")
        .replace(" ]", "]")
        .replace(" :: ", "::")
        .replace(" (", "(")
        .replace("( ", "(")
        .replace(" )", ")")
        .replace("& ", "&")
        .replace(" . ", ".")
        .replace("- ", "-")
}
