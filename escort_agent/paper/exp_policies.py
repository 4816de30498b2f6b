"""Changing policies (the paper's Fig. 6 and 7): the reward without the cordon term, escort loss
and gain with the variable-team policy, and the critics' value maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from escort_sim.eval_hooks import TeamEvent
from escort_sim.metrics import mean_ci

from .experiment import Context, Experiment, Settings
from .exp_density import missing_note, point
from .loss_gain import CURVES, HOW, initial_positioning, repositioning
from .maps import ValueMapTask
from .models import NO_CORDON, TWIN
from .points import EvalPoint
from .rows import breach_mean, breach_reduction_ratio, missing_row, rate, rate_ratio, row, unsettled_row


class NoCordon(Experiment):
    name = "no_cordon"
    title = "Reward without the cordon term (Fig. 6 c-d)"
    paper = ("Retrained with no penalty for obstacles in the cordon, the escorts are up to 26% better at getting "
             "the payload to the goal than the standard policy, but protect the cordon only up to 12% as well.")
    method = ("`models/escorts3_obs50_nocordon.pt` (trained with `reward.cordon_coef=0`) against its twin "
              "`models/escorts3_obs50_twin.pt` (the standard reward; the same start, training seed, recipe and "
              "samples), 3 escorts. Success: ratio "
              "no-cordon / standard (Katz), the largest over densities. Cordon protection: the share of the "
              "standard policy's breach-time reduction against the payload alone that the no-cordon policy "
              "keeps, (B_none - B_nocordon) / (B_none - B_standard), paired bootstrap over episodes; the largest "
              "over densities (the paper's \"up to\").")

    def densities(self, s: Settings) -> tuple[int, ...]:
        return (50,) if s.quick else (10, 30, 50, 70, 90)

    def _pts(self, s: Settings):
        return {n: (point(TWIN, 3, n, s), point(NO_CORDON, 3, n, s), point("none", 0, n, s))
                for n in self.densities(s)}

    def tasks(self, s: Settings) -> list:
        return [p for trio in self._pts(s).values() for p in trio]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        series, best_s, best_b = [], None, None
        for n, (ps, pn, p0) in self._pts(s).items():
            std, nc, none = ctx.result(ps), ctx.result(pn), ctx.result(p0)
            if not (std and nc and none):
                continue
            sr = rate_ratio(nc, std)
            br = breach_reduction_ratio(nc, std, none)
            series.append({"obstacles": n, "success_standard": rate(std)[0], "success_nocordon": rate(nc)[0],
                           "breach_standard": breach_mean(std)[0], "breach_nocordon": breach_mean(nc)[0],
                           "breach_none": breach_mean(none)[0], "success_ratio": sr[0], "success_ratio_ci": sr[1:],
                           "breach_reduction_ratio": br[0], "breach_reduction_ratio_ci": br[1:]})
            if np.isfinite(sr[0]) and (best_s is None or sr[0] > best_s[1][0]):
                best_s = (n, sr)
            if np.isfinite(br[0]) and (best_b is None or br[0] > best_b[1][0]):
                best_b = (n, br)
        note = missing_note(ctx, *[p for trio in self._pts(s).values() for p in trio])
        c1 = "no-cordon / standard policy: success ratio (largest over densities)"
        c2 = "no-cordon policy's share of the standard's breach-time reduction (largest over densities)"
        rows = [row(c1, "1.26", 1.26, "x", *best_s[1], note=f"at {best_s[0]} obstacles") if best_s
                else missing_row(c1, "1.26", note),
                row(c2, "0.12", 0.12, "x", *best_b[1], note=f"at {best_b[0]} obstacles") if best_b
                else missing_row(c2, "0.12", note)]
        return {"rows": rows, "series": series}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import no_cordon_figure

        return no_cordon_figure(entry["series"], out_dir / "no_cordon.png")


LOSS_STEP, GAIN_STEP = 125, 250


def _time_row(claim: str, paper: str, paper_value: float | None, t: dict, note: str) -> dict:
    """A settling-time row from :func:`~escort_agent.paper.loss_gain.repositioning`'s ``t``; a mean
    curve that never settled reads "not settled" (the runs exist; there is no time to compare)."""
    if not math.isfinite(t["steps"]):
        return unsettled_row(claim, paper, paper_value, "steps", "the mean curve never settled; " + note)
    return row(claim, paper, paper_value, "steps", t["steps"], t["lo"], t["hi"], higher_is_better=False, note=note)


def _reference_note(ref: dict, policy_steps: float) -> list[str]:
    """What the privileged interceptor's initial positioning says about the policy's (measured)."""
    if "cordon" not in ref or "gap" not in ref or not all(math.isfinite(x) for x in
                                                           (ref["cordon"]["steps"], ref["gap"]["steps"], policy_steps)):
        return []
    head = (f"Measured reference for the initial positioning: the privileged interceptor (true positions; in "
            f"formation within {ref['gap']['steps']:.0f} steps by the angular gap) takes {ref['cordon']['steps']:.0f} "
            f"steps on the cordon-reward reading, the policy {policy_steps:.0f}")
    if ref["cordon"]["steps"] >= 0.5 * policy_steps:
        return [head + ": most of the cordon reading is the time the crowd takes to reach the cordon after "
                "spawning at least 4.6 m away, which no escort team sets."]
    return [head + ": the privileged team settles the cordon term much sooner, so the policy's initial "
            "positioning itself is slower."]


class LossGain(Experiment):
    name = "loss_gain"
    title = "Escort loss and gain, 4 -> 3 -> 4 (Fig. 7)"
    paper = ("The 1-6 variable-team policy at 90 obstacles; one escort removed at step 125 and added back at 250. "
             "Mean cordon reward of successful runs (1,000 runs): about 15 steps (3 s) to reposition; about 56 "
             "steps (11.2 s) to position initially from the spawn to the maximum reward.")
    method = ("Three points of `models/escorts1-6_obs50.pt` at 90 obstacles: fixed 3, fixed 4, and 4 with slot 3 "
              "removed at step 125 and re-spawned (2.5-3.5 m from the payload) at step 250 "
              "(`escort_sim.eval_hooks.TeamSchedule`), 10x the episodes of a point (1,000 for the full run). "
              "The per-step cordon term of the reward (`escort_sim.eval_hooks.RewardTrace`) averaged over "
              "successful runs; times are read off the curves as in `escort_agent/paper/loss_gain.py`.")

    def _pts(self, s: Settings):
        n = s.long_episodes
        fixed3 = EvalPoint("variable", 3, 90, n, s.seed, trace=True)
        fixed4 = EvalPoint("variable", 4, 90, n, s.seed, trace=True)
        switch = EvalPoint("variable", 4, 90, n, s.seed, trace=True,
                           events=(TeamEvent(LOSS_STEP, "remove", 3), TeamEvent(GAIN_STEP, "add", 3)))
        return fixed3, fixed4, switch

    def _reference(self, s: Settings) -> EvalPoint:
        """The privileged interceptor, fixed 4: its cordon curve times the crowd with escorts that
        are in place at once."""
        return EvalPoint("interceptor", 4, 90, s.long_episodes, s.seed, trace=True)

    def tasks(self, s: Settings) -> list:
        return [*self._pts(s), self._reference(s)]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        pts = self._pts(s)
        res = [ctx.result(p) for p in pts]
        claims = [(kind, key, f"{what} ({label})", paper, val)
                  for key, what, paper, val in (
                      ("initial", "initial positioning, fixed 4, steps from the spawn", "≈ 56 steps", 56.0),
                      ("loss", f"repositioning after the loss at step {LOSS_STEP}", "≈ 15 steps", 15.0),
                      ("gain", f"repositioning after the gain at step {GAIN_STEP}", "≈ 15 steps", 15.0))
                  for kind, label in (("cordon", "cordon reward, the paper's curve"),
                                      ("gap", "formation's largest angular gap"))]
        if not all(res):
            note = missing_note(ctx, *pts)
            return {"rows": [missing_row(c, p, note) for _, _, c, p, _ in claims], "series": {}}
        traces = {kind: {nm: r["traces"][kind] for nm, r in zip(CURVES, res)} for kind in ("cordon", "gap")}
        n_ok = {nm: r["traces"]["cordon"]["n"] for nm, r in zip(CURVES, res)}
        series = {kind: {nm: {k: v for k, v in t.items() if k != "runs"} for nm, t in tr.items()}
                  for kind, tr in traces.items()}
        if min(n_ok.values()) < 2:
            note = "fewer than 2 successful runs in a curve: " + ", ".join(f"{k} {v}" for k, v in n_ok.items())
            return {"rows": [missing_row(c, p, note) for _, _, c, p, _ in claims], "series": series}
        times = {kind: repositioning({k: np.asarray(v["mean"]) for k, v in tr.items()}, LOSS_STEP, GAIN_STEP,
                                     runs={k: np.asarray(v["runs"], np.float64) for k, v in tr.items()})
                 for kind, tr in traces.items()}
        rows = [_time_row(claim, paper, val, times[kind][key], f"{times[kind][key]['boot_valid']}/300 bootstrap "
                          "curves settled") for kind, key, claim, paper, val in claims]
        ref = ctx.result(self._reference(s))
        ref_times = {}
        if ref and ref["traces"]["cordon"]["n"] >= 2:
            for kind, label in (("cordon", "cordon reward"), ("gap", "formation's largest angular gap")):
                t = ref["traces"][kind]
                ref_times[kind] = rt = initial_positioning(np.asarray(t["mean"], np.float64),
                                                           np.asarray(t["runs"], np.float64), LOSS_STEP)
                rows.append(_time_row(f"diagnostic: privileged interceptor, fixed 4, initial positioning ({label})",
                                      "–", None, rt, f"{rt['boot_valid']}/300 bootstrap curves settled; "
                                                     f"{ref['traces']['cordon']['n']} successful runs"))
        return {"rows": rows, "series": series, "successes": n_ok, "times": times,
                "success_rates": {nm: rate(r)[0] for nm, r in zip(CURVES, res)},
                "notes": [f"Times: {HOW}.",
                          "Obstacles spawn at least 4.6 m from the payload, so the cordon term starts near 0 and "
                          "falls as the crowd arrives; the paper's curve rises \"to the maximum reward\". The "
                          "formation's largest angular gap, measured in the same runs, shows when the escorts are "
                          "in place; the cordon-reward reading times the crowd as much as the escorts.",
                          "Successful runs per curve: " + ", ".join(f"{k} {v}" for k, v in n_ok.items()) + "."]
                + _reference_note(ref_times, times["cordon"]["initial"]["steps"]),
                "reference_times": ref_times}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import loss_gain_figure

        return loss_gain_figure(entry, LOSS_STEP, GAIN_STEP, out_dir / "loss_gain.png")


class ValueMap(Experiment):
    name = "value_map"
    title = "Value-function maps, standard vs no-cordon critic (Fig. 6 a-b)"
    paper = ("For each point of a 10 m x 10 m grid around the payload, the critic's value of an escort there "
             "(3-step observation): the standard escorts prefer to keep the cordon area; the no-cordon escorts "
             "show no strong preference for it.")
    method = ("`escort_agent/paper/maps.py`: scenes of the standard-reward twin of the no-cordon policy "
              "(`models/escorts3_obs50_twin.pt`, 3 escorts, 50 obstacles) at step 60, escort 0 moved to each "
              "grid point (it stands there for the 3 observed steps), the twin's and the no-cordon critics on the "
              "same scenes. Cordon preference = (mean value 3-5 m from the payload - mean value 5-7 m) / value "
              "range, per scene; the paper's claim is preference(standard) > preference(no-cordon).")

    def _task(self, s: Settings) -> ValueMapTask:
        return ValueMapTask(critics=(TWIN, NO_CORDON), scene_policy=TWIN, seed=s.seed,
                            scenes=2 if s.quick else 10, grid=11 if s.quick else 21)

    def tasks(self, s: Settings) -> list:
        return [self._task(s)]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        t = self._task(s)
        res = ctx.result(t)
        c_std = "standard critic: cordon preference"
        c_nc = "no-cordon critic: cordon preference"
        c_d = "standard minus no-cordon cordon preference"
        if res is None:
            note = missing_note(ctx, t)
            return {"rows": [missing_row(c, "–", note) for c in (c_std, c_nc, c_d)], "maps": {}}
        maps = res["maps"]
        pref = {k: np.asarray([np.nan if v is None else v for v in m.get("cordon_preference", [])], np.float64)
                for k, m in maps.items()}
        rows = []
        for name, claim, paper in ((TWIN, c_std, "> 0 (keeps the cordon)"), (NO_CORDON, c_nc, "≈ 0 (no preference)")):
            m = maps.get(name, {})
            if "missing" in m or not len(pref.get(name, [])):
                rows.append(missing_row(claim, paper, m.get("missing", "no scenes")))
            else:
                rows.append(row(claim, paper, None, "", *mean_ci(pref[name][np.isfinite(pref[name])])))
        if all(len(pref.get(k, [])) for k in (TWIN, NO_CORDON)) and not any("missing" in maps[k] for k in maps):
            d = pref[TWIN] - pref[NO_CORDON]
            rows.append(row(c_d, "> 0", 0.0, "", *mean_ci(d[np.isfinite(d)]), kind="above"))
        else:
            rows.append(missing_row(c_d, "> 0", "needs both critics"))
        return {"rows": rows, "maps": maps, "scene": res.get("scene"), "scene_episodes": res.get("scene_episodes")}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import value_map_figure

        return value_map_figure(entry, out_dir / "value_map.png")
