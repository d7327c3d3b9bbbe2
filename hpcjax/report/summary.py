"""The README's one results table: a handful of headline rows read from the shipped study JSONs
(docs/results/human_study.json, person_study.json, task_study.json, reliability_study.json, tuner_study.json), each row linking to the
docs page that holds the whole study, so the README's numbers are generated like every other.

    python -m hpcjax.report.summary [--results docs/results] [--docs .]

writes docs/results/summary.md and refreshes its block in README.md. The links are relative to
the README, where the table is read.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hpcjax.report import human_study, paper, readme

STUDIES = ("human", "person", "task", "reliability", "tuner")
PAGES = {"human": "docs/human_study.md", "person": "docs/human_study.md", "task": "docs/tasks.md",
         "reliability": "docs/tasks.md", "tuner": "docs/tuners.md"}


def load(results: Path) -> dict:
    """{study: its JSON} for the studies of STUDIES; ValueError naming a missing file."""
    out = {}
    for s in STUDIES:
        path = Path(results) / f"{s}_study.json"
        if not path.is_file():
            raise ValueError(f"no {path}: run python -m hpcjax.report.{s}_study first")
        out[s] = json.loads(path.read_text())
    return out


def person_label(algo: str) -> str:
    from hpcjax.report import person_study

    return person_study._label(algo)


def _paper_rate(algo: str) -> str:
    pv = paper.PAPER_TABLE1[algo].get("success")
    return "—" if pv is None else f"{pv[0]:.2f}"


def _link(study: str) -> str:
    return f"[{Path(PAGES[study]).stem.replace('_', ' ')}]({PAGES[study]})"


def rows(data: dict) -> list[tuple[str, str, str, str]]:
    """(result, measured, paper, page link) per headline row."""
    human, task, tuner = data["human"], data["task"], data["tuner"]
    out = []
    for a in human_study.BENCH:  # Table 1: the four arms without a physical human
        out.append((f"Table 1, level: success (evaluation pass), {paper.algo_label(a)}, human = none",
                    human_study._rate(human["table1"]["none"][a]["success_eval"]), _paper_rate(a), _link("human")))
    gap = paper.PAPER_TABLE1["cmarl"]["success"][0] - paper.PAPER_TABLE1["single"]["success"][0]
    for m in human["models"]:  # the paper's question: does knowing the human help?
        out.append((f"w/human − wout/human success, human = {m} (paired)",
                    human_study._delta(human["table1"][m]["single"]["vs_cmarl"]["success_eval"]), f"+{gap:.2f}",
                    _link("human")))
    person = data["person"]  # the same question under a person who adapts like one (issue 32)
    for a in ("cmarl", "cmarl_pred", "single"):
        out.append((f"Table 1, level: success (evaluation pass), {person_label(a)}, human = person",
                    human_study._rate(person["table1"]["person"][a]["success_eval"]),
                    _paper_rate(a) if a in paper.PAPER_TABLE1 else "—", _link("person")))
    out.append(("w/human − wout/human success, human = person (paired)",
                human_study._delta(person["table1"]["person"]["single"]["vs_cmarl"]), f"+{gap:.2f}", _link("person")))
    v = person["v"]["person"]["cmarl_pred"]
    out.append(("corr(0.15 v, v̄) of the learned model of the human (cmarl_pred), human = person",
                f"{v['corr']:.2f} [{v['corr_ci95'][0]:.2f}, {v['corr_ci95'][1]:.2f}] (ceiling {v['ceiling']:.2f})", "—",
                _link("person")))
    rel = data["reliability"]["studies"]["none"]["paper"]  # the paper's procedure on every task (issue 33)
    for t in ("level", "fast", "ramp", "ramp_learnable"):
        out.append((f"Reliability, {t} from its own screened set and λ_o: success (evaluation pass), cmarl, human = none",
                    human_study._rate(rel[t]["success_eval"]), "—", _link("reliability")))
    for t in ("fast", "ramp", "ramp_learnable"):  # the same tasks before issue 33
        r = task["reliability"]["none"][t]
        out.append((f"Reliability before issue 33 (level's set and λ_o), {t}: success (evaluation pass), cmarl, human = none",
                    human_study._rate(r["success_eval"]), "—", _link("task")))
    for h, budgets in tuner["recommendation"].items():  # the tuner comparison's answer per human and budget
        for b, rec in budgets.items():
            p = rec["pooled"][rec["best"]]
            out.append((f"Tuners, {b} walks: recommended method, kept-impedance success over "
                        f"{len(rec['studies'])} stud{'y' if len(rec['studies']) == 1 else 'ies'}, human = {h}",
                        f"{paper.algo_label(rec['best'])}: {human_study._rate(p)}", "—", _link("tuner")))
    return out


def render(data: dict) -> str:
    lines = human_study._head("result", "measured [95 % CI] (k/n)", "paper", "details")
    lines += [f"| {r} | {m} | {p} | {link} |" for r, m, p, link in rows(data)]
    return ("\n".join(lines) + "\n\nEvery row is read from `docs/results/*_study.json` by `python -m hpcjax.report.summary`. "
            "The human study's runs (human = none, authors, adaptive) predate issues 21 and 25: their reliability tasks "
            "are the ones now named `fast_fixed_window` and `ramp_world_hips`, and issue 25 changed trials' last bits; "
            "the person study's runs (human = person) are of this version, and so are the reliability study's of issue 33 "
            "(each task from its own screened set, with its own λ_o); the rows \"before issue 33\" ran with level "
            "ground's set and λ_o on every task. Every study ran before issue 36 on the closed form in XLA; the native "
            "walk, the default since, gives the same walks to 1e-9 on level, ramp and ramp_learnable and within the closed "
            "form's own FMA spread on the others ([performance](docs/performance.md)).\n")


def main(argv=None) -> int:
    from hpcjax import io

    p = argparse.ArgumentParser(prog="python -m hpcjax.report.summary", description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="docs/results", help="folder of the study JSONs; summary.md is written there")
    p.add_argument("--docs", default=".", help=readme.DOCS_HELP)
    a = p.parse_args(argv)
    try:
        md = render(load(Path(a.results)))
        out = Path(a.results) / "summary.md"
        io.atomic_write_text(out, md)
        if a.docs:
            readme.fill_docs(Path(a.docs), out.as_posix(), md)
    except ValueError as e:
        print(f"summary: error: {e}", file=sys.stderr)
        return 2
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
