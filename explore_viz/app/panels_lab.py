"""The lab-bench part of the panel: compare policies, fork the current run, pick whose maps the
agent folders show, watch a training run; and the overlaid plots (one curve per run)."""

from __future__ import annotations

import html

import numpy as np
import viser
import viser.uplot as uplot

from explore_viz.app.replies import Act, Notice
from explore_viz.app.runs import MAX_RUNS
from explore_viz.app.session import Session
from explore_viz.app.snapshot import Snapshot
from explore_viz.app.watch import Watching

RUN_STROKES = ("rgb(20,20,20)", "rgb(31,119,180)", "rgb(214,39,40)", "rgb(44,160,44)")  # run 0..3
SAME_POLICY = "same policy"
TOP_ORDER = -1000.0  # viser shows smaller orders first: the Training run folder above everything
_BOX = '<div style="font-size:0.875em;line-height:1.45;padding:0 0.6em 0.4em">'


def run_line(i: int, run: Snapshot) -> str:
    """One run's readout: step, coverage, J, D_shared, comm actions so far, lost links and late
    messages (comm knobs on), when it finished."""
    done = f" · <b>done at step {run.done_step}</b>" if run.done_step is not None else ""
    if run.comm_knobs_set:  # the comm knobs (#19) are on
        done = f" · lost links {run.lost_links} · late {run.late_sent}{done}"
    # a policy outside its training condition: a marker by its name, the note under the line
    marker = ' <span title="runs outside its training condition">&#9888;</span>' if run.trained_note else ""
    note = (f'<div data-run-note="{i}" style="opacity:0.8">&#9888; {html.escape(run.trained_note)}</div>'
            if run.trained_note else "")
    return (f'<div data-run="{i}"><span style="color:{RUN_STROKES[i % len(RUN_STROKES)]}">&#9632;</span> '
            f"<b>{html.escape(run.run_name)}</b>{marker} · step {run.step} · "
            f"coverage {100.0 * run.team_coverage:.1f} % · "
            f"J {run.jaccard:.3f} · D_shared {run.d_shared} · comm {run.comm_actions}{done}{note}</div>")


def runs_html(snap: Snapshot) -> str:
    """Every run's line, or nothing for a single run (the main readout says it all)."""
    if not snap.others:
        return ""
    return _BOX + "\n".join(run_line(i, r) for i, r in enumerate(snap.runs)) + "</div>"


def _padded(values: list[np.ndarray], length: int) -> list[np.ndarray]:
    """Curves of finished runs held at their last value up to `length` (a finished run waits)."""
    return [np.concatenate([v, np.full(length - len(v), v[-1] if len(v) else np.nan)]) for v in values]


def compare_plot_data(snap: Snapshot) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """(coverage data, D_shared data) with one column per run, on the longest run's steps."""
    runs = snap.runs
    length = max(len(r.history["step"]) for r in runs)
    steps = np.arange(length, dtype=np.float64) + (runs[0].history["step"][0] if length else 0.0)
    cov = _padded([r.history["team"] for r in runs], length)
    ds = _padded([r.history["d_shared"] for r in runs], length)
    return (steps, *cov), (steps, *ds)


def compare_series(names: list[str], what: str) -> tuple[uplot.Series, ...]:
    return (uplot.Series(label="step"),
            *(uplot.Series(label=f"{n} {what}", stroke=RUN_STROKES[i % len(RUN_STROKES)], width=2)
              for i, n in enumerate(names)))


class LabPanel:
    """The "Lab bench" folder: Compare, Fork here, Single run, Maps of run, Watch training run."""

    def __init__(self, gui: viser.GuiApi, snap: Snapshot, act: Act, session: Session, watching: Watching,
                 policies: list[str], watch: str | None = None) -> None:
        self.watching = watching
        self._names: list[str] = []
        baselines = [p for p in policies if "/" not in p and p != "manual"]
        with gui.add_folder("Lab bench", expand_by_default=False) as self.folder:
            self.compare_text = gui.add_text(
                "Compare policies", initial_value=", ".join(dict.fromkeys([snap.policy, *baselines[:1]])),
                hint=f"2-{MAX_RUNS}, comma-separated: a policy folder, or one of {', '.join(policies)}")
            self.compare = gui.add_button("Compare", icon=viser.Icon.LAYOUT_COLUMNS)
            self.fork_policy = gui.add_dropdown("Fork policy", [SAME_POLICY, *policies], initial_value=SAME_POLICY,
                                                hint="what the fork steps with from the fork on")
            self.fork = gui.add_button("Fork here", icon=viser.Icon.GIT_FORK)
            self.single = gui.add_button("Single run")
            self.maps_of = gui.add_dropdown("Maps of run", [snap.run_name], initial_value=snap.run_name,
                                            hint="whose agents the agent folders (maps, Force comm) show")
            self.watch_text = gui.add_text("Watch training run", initial_value=watch or "",
                                           hint="a train --out folder: its train.csv live, its newest policy "
                                                "loaded at each checkpoint")
            self.watch = gui.add_button("Watch", icon=viser.Icon.EYE)
        # The watched run's curve heads the panel (above Simulation): in view, not below the fold.
        with gui.add_folder("Training run", order=TOP_ORDER, visible=False) as self.training_folder:
            self.watch_status = gui.add_html("")
            self.train_plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1)), (uplot.Series(label="update"),
                                             uplot.Series(label="episode coverage", stroke="rgb(31,119,180)", width=2)),
                title="training: episode coverage", scales={"x": uplot.Scale(time=False, auto=True),
                                                            "y": uplot.Scale(range=(0.0, 1.0))},
                legend=uplot.Legend(show=True), aspect=2.4)
        runs = session.runs
        self.compare.on_click(lambda e: act(e.client, runs.compare, self.compare_text.value.split(",")))
        self.fork.on_click(lambda e: act(
            e.client, runs.fork, None, None if self.fork_policy.value == SAME_POLICY else self.fork_policy.value))
        self.single.on_click(lambda e: act(e.client, runs.single_run))
        self.watch.on_click(lambda e: act(e.client, self.start_watch, self.watch_text.value))
        self.maps_of.on_update(lambda e: None if e.client is None or self.maps_of.value not in self._names else
                               act(e.client, runs.select, self._names.index(self.maps_of.value)))

    def start_watch(self, folder: str) -> Notice:
        """Watch training run: the folder's policy loaded, its curve shown above the panel."""
        notice = self.watching.start(folder)
        self.show_watch()
        return notice

    def show_watch(self) -> None:
        """The watched run's line and curve, read anew (nothing while none is watched)."""
        status = self.watching.status()
        if status is not None:
            self.show_training(*status)

    def update(self, snap: Snapshot) -> None:
        names = [r.run_name for r in snap.runs]
        if names != self._names:
            self._names = names
            self.maps_of.options = names
        if self.maps_of.value != names[snap.selected]:
            self.maps_of.value = names[snap.selected]

    def show_training(self, status: str, curve: tuple[np.ndarray, np.ndarray] | None) -> None:
        self.watch_status.content = f"{_BOX}{status}</div>"
        self.training_folder.visible = True
        if curve is not None and len(curve[0]):
            self.train_plot.data = curve
