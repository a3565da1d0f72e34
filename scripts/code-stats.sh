#!/usr/bin/env bash
# Code-size figures for a restructuring's before/after: lines per crate (src only, then with
# tests and benches), the largest files, the longest functions, and the workspace's crate graph.
# `scripts/code-stats.sh [N]` from the project root; N rows of each top list (default 15).
set -eu
cd "$(dirname "$0")/.."
n=${1:-15}
rs() { find "$@" -name '*.rs' -not -path '*/target/*' 2>/dev/null; }
echo "## lines per crate (src/)"
total=0
for toml in $(find . -name Cargo.toml -not -path './target/*' | sort); do
    dir=$(dirname "$toml")
    [ -d "$dir/src" ] || continue
    name=$(sed -n 's/^name = "\(.*\)"/\1/p' "$toml" | head -1)
    lines=$(rs "$dir/src" | xargs cat 2>/dev/null | wc -l)
    [ "$dir" = . ] && lines=$(rs ./src | xargs cat | wc -l)
    total=$((total + lines))
    printf '%-24s %6d\n' "$name" "$lines"
done
printf '%-24s %6d\n' "(all src)" "$total"
printf '%-24s %6d\n' "(tests, benches)" "$(rs ./tests ./benches | xargs cat | wc -l)"
echo
echo "## largest files"
rs . | xargs wc -l | grep -v ' total$' | sort -rn | head -"$n"
echo
echo "## longest functions (rustfmt layout: a fn ends at the first '}' at its own indent)"
rs . | while read -r f; do
    awk -v file="$f" '
        match($0, /^ *((pub(\([a-z]+\))? )?(async )?(unsafe )?(const )?)fn [a-zA-Z0-9_]+/) {
            if (depth == "") { ind = match($0, /[^ ]/) - 1; line0 = NR; fname = $0;
                sub(/^ */, "", fname); sub(/\(.*/, "", fname); sub(/.*fn /, "", fname);
                if ($0 ~ /;[ ]*$/ || $0 ~ /\}[ ]*$/) next; depth = ind; next }
        }
        depth != "" {
            closer = sprintf("%" depth "s}", "");
            if (depth == 0) closer = "}";
            if ($0 == closer) { printf "%d %s:%d %s\n", NR - line0 + 1, file, line0, fname; depth = "" }
        }' "$f"
done | sort -rn | head -"$n"
echo
echo "## workspace crate graph (normal dependencies)"
cargo metadata --format-version 1 --no-deps 2>/dev/null | python3 -c '
import json, sys
m = json.load(sys.stdin)
names = {p["name"] for p in m["packages"]}
for p in sorted(m["packages"], key=lambda p: p["name"]):
    deps = sorted(d["name"] for d in p["dependencies"] if d["name"] in names and d["kind"] is None)
    print("%-24s -> %s" % (p["name"], ", ".join(deps) or "(none)"))
'
