//! `docs/reference/cli.md` from the clap definitions (every subcommand, its arguments, their
//! defaults and help) and the exit statuses [`crate::exit::Exit`] decides.

use clap::CommandFactory;

use crate::cli::flags::Cli;
use crate::exit::Exit;

pub fn generate() -> String {
    let mut root = Cli::command();
    root.build();
    let mut out = String::from(
        "# Command-line reference

<!-- Generated from the clap definitions (src/cli/flags.rs) and the exit statuses (src/exit.rs)
     by src/reference/cli.rs: do not edit; rewrite with
     `RIG_WRITE_DOCS=1 cargo test -p rig --lib reference`. -->

`rig` with no command is `rig run` of the built-in default scenario (`scenarios/default.toml`).
`rig <command> --help` prints the same as below.

",
    );
    out.push_str(&format!("{}\n\n", root.get_about().map(|a| a.to_string()).unwrap_or_default()));
    out.push_str("## Commands\n\n| command | what it does |\n| --- | --- |\n");
    let subs: Vec<&clap::Command> =
        root.get_subcommands().filter(|c| !c.is_hide_set() && c.get_name() != "help").collect();
    for c in &subs {
        out.push_str(&format!(
            "| [`rig {}`](#rig-{}) | {} |\n",
            c.get_name(),
            c.get_name(),
            cell(&first_line(c.get_about()))
        ));
    }
    out.push_str("\n## Exit status\n\nEvery command exits with one of these (decided in `src/exit.rs`):\n\n");
    out.push_str("| status | meaning |\n| --- | --- |\n");
    for (code, meaning) in Exit::TABLE {
        out.push_str(&format!("| {code} | {} |\n", cell(meaning)));
    }
    for c in subs {
        command(&mut out, &format!("rig {}", c.get_name()), c);
    }
    out
}

fn command(out: &mut String, name: &str, c: &clap::Command) {
    out.push_str(&format!("\n## `{name}`\n\n"));
    let about = c.get_long_about().or(c.get_about()).map(|a| a.to_string()).unwrap_or_default();
    if !about.is_empty() {
        out.push_str(&format!("{}\n\n", about.trim()));
    }
    let usage = c.clone().render_usage().to_string();
    let usage = usage.trim_start_matches("Usage: ");
    out.push_str(&format!("```text\n{}\n```\n\n", usage.trim()));
    let args: Vec<&clap::Arg> =
        c.get_arguments().filter(|a| !a.is_hide_set() && a.get_id() != "help" && a.get_id() != "version").collect();
    if !args.is_empty() {
        out.push_str("| argument | default | meaning |\n| --- | --- | --- |\n");
        for a in args {
            out.push_str(&format!("| {} | {} | {} |\n", cell(&spelling(a)), cell(&default(a)), cell(&help(a))));
        }
    }
    let subs: Vec<&clap::Command> =
        c.get_subcommands().filter(|s| !s.is_hide_set() && s.get_name() != "help").collect();
    for s in subs {
        command(out, &format!("{name} {}", s.get_name()), s);
    }
}

/// `--duration <S>`, `-o, --out <DIR>`, `<SCENARIO>`.
fn spelling(a: &clap::Arg) -> String {
    let value = a
        .get_value_names()
        .map(|v| v.iter().map(|n| format!("<{n}>")).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|| format!("<{}>", a.get_id().as_str().to_uppercase()));
    let takes = a.get_action().takes_values();
    let mut names = vec![];
    if let Some(s) = a.get_short() {
        names.push(format!("-{s}"));
    }
    if let Some(l) = a.get_long() {
        names.push(format!("--{l}"));
    }
    for alias in a.get_visible_aliases().unwrap_or_default() {
        names.push(format!("--{alias}"));
    }
    if names.is_empty() {
        let many = matches!(a.get_num_args(), Some(r) if r.max_values() > 1);
        return format!("`{value}{}`", if many { "..." } else { "" });
    }
    let optional_value = matches!(a.get_num_args(), Some(r) if r.min_values() == 0 && r.max_values() > 0);
    let v = if !takes {
        String::new()
    } else if optional_value {
        format!(" [{value}]")
    } else {
        format!(" {value}")
    };
    format!("`{}{v}`", names.join(", "))
}

fn default(a: &clap::Arg) -> String {
    // A switch's `false` says nothing.
    if !a.get_action().takes_values() {
        return String::new();
    }
    let d: Vec<String> = a.get_default_values().iter().map(|v| v.to_string_lossy().into_owned()).collect();
    let mut s = if d.is_empty() { String::new() } else { format!("`{}`", d.join(" ")) };
    if a.is_required_set() {
        s = "required".to_string();
    }
    let choices: Vec<String> =
        a.get_possible_values().iter().filter(|p| !p.is_hide_set()).map(|p| format!("`{}`", p.get_name())).collect();
    if !choices.is_empty() && a.get_action().takes_values() {
        s.push_str(&format!("{}one of {}", if s.is_empty() { "" } else { "; " }, choices.join(", ")));
    }
    s
}

fn help(a: &clap::Arg) -> String {
    a.get_long_help()
        .or(a.get_help())
        .map(|h| h.to_string().split_whitespace().collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn first_line(s: Option<&clap::builder::StyledStr>) -> String {
    s.map(|s| s.to_string().lines().next().unwrap_or("").to_string()).unwrap_or_default()
}

fn cell(s: &str) -> String {
    s.replace('\n', " ").replace('|', "\\|")
}
