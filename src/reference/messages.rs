//! `docs/reference/messages.md` from the message catalogue (`contract/src/catalogue.rs`) and the
//! layouts (`contract/src/msg.rs`): every topic with its producers and its rate in the default
//! scenario (counted in a simulated run), every message's fields with type, unit, byte offset and
//! size (checked against the compiled layout's size), and the protocol's constants with their
//! values.

use std::collections::BTreeMap;

use rig_contract::catalogue::{EveryMessage, Message, Topic, TopicVisitor, topic};
use rig_contract::scenario::Scenario;

use super::rust::{self, Items};

/// One topic as the catalogue declares it.
struct Declared {
    name: String,
    message: String,
    publishers: String,
    doc: String,
    recorded: bool,
}

/// The topic declarations of the `catalogue!` invocation, with their doc comments: the
/// `recorded` and `control` blocks, one `NAME: [topic|family] Type = "name", by [Roles]` each.
fn declared() -> (Vec<String>, Vec<Declared>) {
    let src = std::fs::read_to_string(rust::root().join("contract/src/catalogue.rs")).expect("the catalogue's source");
    let body = src.rsplit("catalogue! {").next().expect("the catalogue's invocation");
    let body = body.split("#[cfg(test)]").next().unwrap_or(body);
    let mut messages = vec![];
    let mut topics = vec![];
    let mut block = "";
    let (mut doc, mut decl) = (Vec::<String>::new(), String::new());
    for line in body.lines().map(str::trim) {
        if let Some(b) = ["messages {", "recorded {", "control {"].iter().find(|b| line.starts_with(**b)) {
            block = b.trim_end_matches(" {");
            continue;
        }
        if line.starts_with("//") && !line.starts_with("///") {
            continue;
        }
        match block {
            "messages" => {
                if let Some(name) =
                    line.split_whitespace().next().filter(|n| n.chars().next().is_some_and(char::is_uppercase))
                {
                    messages.push(name.to_string());
                }
            }
            "recorded" | "control" => {
                if let Some(d) = line.strip_prefix("///") {
                    doc.push(d.trim().to_string());
                    continue;
                }
                decl.push(' ');
                decl.push_str(line);
                if !decl.contains(';') {
                    continue;
                }
                let d = std::mem::take(&mut decl);
                let (_, rest) = d.split_once(':').expect("NAME: declaration");
                let (lhs, rhs) = rest.split_once('=').expect("a topic's name");
                let words: Vec<&str> = lhs.split_whitespace().collect();
                let family = words.first() == Some(&"family");
                let message = words.last().expect("a topic's type").to_string();
                let name = rhs.split('"').nth(1).expect("a quoted topic name").to_string();
                let publishers = rhs.split_once('[').and_then(|(_, r)| r.split_once(']')).map(|(p, _)| p).unwrap_or("");
                topics.push(Declared {
                    name: if family { format!("{name}/<role>") } else { name },
                    message,
                    publishers: publishers.split(',').map(|p| p.trim().to_lowercase()).collect::<Vec<_>>().join(", "),
                    doc: rust::plain(&std::mem::take(&mut doc).join(" ")),
                    recorded: block == "recorded",
                });
            }
            _ => {}
        }
    }
    (messages, topics)
}

/// Counts the messages of each topic of a simulated run.
#[derive(Default)]
struct Count(BTreeMap<String, u64>);

impl EveryMessage for Count {
    fn message<T: Message>(&mut self, topic: &Topic<T>, _: &T) {
        *self.0.entry(topic.name()).or_default() += 1;
    }
}

/// A message's compiled size by its type name, through the catalogue's typed topics.
struct Size;
impl TopicVisitor for Size {
    type Output = (&'static str, usize);
    fn visit<T: Message>(self, _: Topic<T>) -> Self::Output {
        (T::TYPE_NAME, std::mem::size_of::<T>())
    }
}

/// Size in bytes of a field type, and its Python `struct` code (`None`: not a layout type).
fn layout_of(t: &syn::Type, items: &Items) -> Option<(usize, String)> {
    match t {
        syn::Type::Array(a) => {
            let n = items.eval(&a.len)? as usize;
            let (size, code) = layout_of(&a.elem, items)?;
            // Bytes are text: one `s` code of n bytes.
            Some((n * size, if code == "B" { format!("{n}s") } else { code.repeat(n) }))
        }
        syn::Type::Path(p) => {
            let name = p.path.segments.last()?.ident.to_string();
            Some(match name.as_str() {
                "f64" => (8, "d".into()),
                "u64" => (8, "Q".into()),
                "i64" => (8, "q".into()),
                "f32" => (4, "f".into()),
                "u32" => (4, "I".into()),
                "i32" => (4, "i".into()),
                "u16" => (2, "H".into()),
                "u8" => (1, "B".into()),
                _ => {
                    let s = items.structs.get(&name)?;
                    let mut size = 0;
                    let mut code = String::new();
                    for f in &s.fields {
                        let (n, c) = layout_of(&f.ty, items)?;
                        size += n;
                        code.push_str(&c);
                    }
                    (size, code)
                }
            })
        }
        _ => None,
    }
}

pub fn generate() -> String {
    let items = Items::of(&[(
        rust::root().join("contract/src/msg.rs"),
        rust::parse_file(&rust::root().join("contract/src/msg.rs")),
    )]);
    let (messages, topics) = declared();
    let sizes: BTreeMap<&str, usize> = topic::layouts().into_iter().collect();

    // Rates: a simulated run of the default scenario, 2 s, counted per topic.
    let mut scenario = Scenario::from_toml(include_str!("../../scenarios/default.toml"), "scenarios/default.toml")
        .expect("the default scenario is valid");
    const SECONDS: f64 = 2.0;
    scenario.duration_s = SECONDS;
    let mut count = Count::default();
    rig_sim::Simulation::new(&scenario).run(&mut count);

    let mut out = String::from(
        "# Message reference

<!-- Generated from contract/src/catalogue.rs and contract/src/msg.rs by src/reference/messages.rs:
     do not edit; rewrite with `RIG_WRITE_DOCS=1 cargo test -p rig --lib reference`. -->

What the rig's processes publish to each other and what `run.mcap` logs, for someone writing a
loop in Python, C or C++ (docs/contract.md says how a loop takes part in a run). Every message is
a `#[repr(C)]` struct of little-endian integers and IEEE 754 doubles without padding: its bytes
on the bus are the table below, in order. On the bus a topic is the iceoryx2 service
`rig/<run id>/<topic>`; in the log it is the channel `/<topic>`, protobuf-encoded with the same
field names (numbered from 1 in this order). Times are integer nanoseconds, units are in the
field names (`_m` metres, `_rad` radians, `_rad_s` rad/s, `_rpm` rotor RPM, `_ns` ns).
",
    );
    out.push_str(&format!(
        "\nLayout version: **{}** (`LAYOUT_VERSION`; a process refuses peers built with another).\n",
        items
            .consts
            .iter()
            .find(|(_, c)| c.ident == "LAYOUT_VERSION")
            .and_then(|(_, c)| items.eval(&c.expr))
            .expect("LAYOUT_VERSION")
    ));

    out.push_str("\n## Topics\n\nIn the recorder's drain order (causes before effects), then the run's plumbing (never logged). ");
    out.push_str(&format!(
        "The rate is what a {SECONDS} s `rig sim` of the default scenario (`scenarios/default.toml`) publishes; \
         `rig run` only: topics of the processes and the launcher.\n\n"
    ));
    out.push_str("| topic | message | published by | rate in the default scenario | logged | what |\n| --- | --- | --- | --- | --- | --- |\n");
    for t in &topics {
        let rate = match count.0.get(&t.name) {
            Some(n) => format!("{:.0} Hz", *n as f64 / SECONDS),
            None if t.name == "position/reference" || t.name == "plant/state" => "0 Hz".into(),
            None => "not in the default `rig sim` (see what)".into(),
        };
        out.push_str(&format!(
            "| `{}` | [`{}`](#{}) | {} | {} | {} | {} |\n",
            t.name,
            t.message,
            t.message.to_lowercase(),
            t.publishers,
            rate,
            if t.recorded { "yes" } else { "no" },
            rust::cell(&t.doc)
        ));
    }

    // Every struct a message holds, after the messages, once.
    let mut order: Vec<String> = messages.clone();
    let mut i = 0;
    while i < order.len() {
        if let Some(s) = items.structs.get(&order[i]) {
            for f in &s.fields {
                let inner = match &f.ty {
                    syn::Type::Array(a) => &*a.elem,
                    t => t,
                };
                if let syn::Type::Path(p) = inner
                    && let Some(seg) = p.path.segments.last()
                    && items.structs.contains_key(&seg.ident.to_string())
                    && !order.contains(&seg.ident.to_string())
                {
                    order.push(seg.ident.to_string());
                }
            }
        }
        i += 1;
    }

    out.push_str("\n## Messages\n");
    for name in &order {
        let s = items.structs.get(name).unwrap_or_else(|| panic!("contract/src/msg.rs has no struct {name}"));
        let (size, code) = syn::parse_str::<syn::Type>(name)
            .ok()
            .and_then(|t| layout_of(&t, &items))
            .unwrap_or_else(|| panic!("{name}: a field of a type the reference cannot size"));
        if messages.contains(name) {
            let compiled = sizes.get(format!("rig::{name}").as_str()).copied().or_else(|| {
                topics
                    .iter()
                    .find(|t| &t.message == name)
                    .and_then(|t| topic::visit(&t.name.replace("<role>", "plant"), Size))
                    .map(|(_, n)| n)
            });
            assert_eq!(
                compiled,
                Some(size),
                "{name}: the source's fields add up to {size} bytes, the compiled layout differs"
            );
        }
        out.push_str(&format!("\n### `{name}`\n\n"));
        let doc = rust::docs(&s.attrs);
        if !doc.is_empty() {
            out.push_str(&format!("{doc}\n\n"));
        }
        out.push_str(&format!("{size} bytes; Python: `struct.Struct(\"<{code}\")`.\n\n"));
        out.push_str("| offset | size | field | type | unit | meaning |\n| --- | --- | --- | --- | --- | --- |\n");
        let mut offset = 0;
        for f in &s.fields {
            let fname = f.ident.as_ref().map(|i| i.to_string()).unwrap_or_default();
            let (n, _) =
                layout_of(&f.ty, &items).unwrap_or_else(|| panic!("{name}.{fname}: a type the reference cannot size"));
            let mut doc = rust::first_paragraph(&rust::docs(&f.attrs));
            let ty = rust::text(&f.ty);
            if doc.is_empty() && items.structs.contains_key(&ty) {
                doc = format!("see [`{ty}`](#{})", ty.to_lowercase());
            }
            let ty = items.consts.iter().fold(ty, |t, (_, c)| match items.eval(&c.expr) {
                Some(v) if t.contains(&c.ident.to_string()) => t.replace(&c.ident.to_string(), &v.to_string()),
                _ => t,
            });
            out.push_str(&format!(
                "| {offset} | {n} | `{fname}` | `{ty}` | {} | {} |\n",
                rust::cell(&super::scenario::unit(&fname, &doc)),
                rust::cell(&doc)
            ));
            offset += n;
        }
    }

    out.push_str("\n## Constants\n\nThe values a loop compares fields with (flags are bits of a `flags` field).\n\n");
    out.push_str("| constant | value | meaning |\n| --- | --- | --- |\n");
    for (module, c) in &items.consts {
        let Some(v) = items.eval(&c.expr) else { continue };
        let name = if module.is_empty() { c.ident.to_string() } else { format!("{module}::{}", c.ident) };
        let value = if rust::text(&c.expr).contains("<<") {
            format!("{v} (`{}`)", quote::ToTokens::to_token_stream(&c.expr))
        } else if v == u64::MAX as u128 {
            format!("{v} (`u64::MAX`)")
        } else {
            v.to_string()
        };
        out.push_str(&format!(
            "| `{name}` | {value} | {} |\n",
            rust::cell(&rust::first_paragraph(&rust::docs(&c.attrs)))
        ));
    }
    // Enums with explicit values (`Role`): the numbers a `role` field holds.
    for (name, e) in &items.enums {
        for v in &e.variants {
            if let Some((_, d)) = &v.discriminant
                && let Some(n) = items.eval(d)
            {
                let doc = rust::first_paragraph(&rust::docs(&v.attrs));
                let role = v.ident.to_string().to_lowercase();
                let meaning = if doc.is_empty() { format!("the {role} process") } else { doc };
                out.push_str(&format!("| `{name}::{}` | {n} | {} |\n", v.ident, rust::cell(&meaning)));
            }
        }
    }
    out
}

/// The messages a loop speaks and the constants it compares with, cut from the generated
/// reference (`docs/contract.md` carries them).
pub fn for_a_loop(reference: &str) -> String {
    const MESSAGES: [&str; 8] = [
        "Header",
        "PlantState",
        "AttitudeSetpoint",
        "RotorCommand",
        "AttitudeInternals",
        "AxisInternals",
        "RunControl",
        "Ready",
    ];
    const MORE: [&str; 1] = ["LoopRelease"];
    let mut out = String::from(
        "\n<!-- Cut from docs/reference/messages.md by src/reference/messages.rs: do not edit; rewrite with\n     `RIG_WRITE_DOCS=1 cargo test -p rig --lib reference`. -->\n",
    );
    for name in MESSAGES.iter().chain(&MORE) {
        let head = format!("\n### `{name}`\n");
        let start = reference.find(&head).unwrap_or_else(|| panic!("the reference has no {name}"));
        let rest = &reference[start + head.len()..];
        let end = rest.find("\n### ").or_else(|| rest.find("\n## ")).unwrap_or(rest.len());
        out.push_str(&format!("\n#### `{name}`\n{}", &rest[..end]));
        if !out.ends_with('\n') {
            out.push('\n');
        }
    }
    out.push_str("\n#### Constants\n\n| constant | value | meaning |\n| --- | --- | --- |\n");
    for line in reference.lines().filter(|l| {
        ["| `control::", "| `release_flags::", "| `NO_SEQ`", "| `LAYOUT_VERSION`", "| `Role::", "| `state_flags::"]
            .iter()
            .any(|p| l.starts_with(p))
    }) {
        out.push_str(line);
        out.push('\n');
    }
    out.push('\n');
    out
}
