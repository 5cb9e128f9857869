"""Replace the <!-- bench:NAME --> blocks of BENCHMARKS.md with a run's outputs."""
import re, sys, pathlib
md_path, run, pareto = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
md = open(md_path).read()
src = {
    "scenes-mfs": ("md", run / "csv-scenes/scenes.md"),
    "scenes-escape": ("md", run / "csv-scenes-escape/scenes.md"),
    "pareto": ("md", pareto / "pareto.md"),
    "phase": ("txt", run / "phase.txt"),
    "automaton": ("txt", run / "automaton.txt"),
    "density": ("txt", run / "density.txt"),
    "light": ("txt", run / "light.txt"),
    "render": ("txt", run / "render.txt"),
    "path": ("txt", run / "path.txt"),
}
for name, (kind, p) in src.items():
    body = p.read_text().rstrip("\n")
    if kind == "txt":
        body = "```\n" + "\n".join(l for l in body.split("\n") if not l.startswith("wrote ")) + "\n```"
    pat = re.compile(r"(<!-- bench:%s -->\n).*?(\n<!-- /bench:%s -->)" % (re.escape(name), re.escape(name)), re.S)
    md, n = pat.subn(lambda m: m.group(1) + body + m.group(2), md)
    assert n == 1, name
open(md_path, "w").write(md)
