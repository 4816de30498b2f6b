"""Escort efficacy against obstacle density (the paper's Fig. 3 a-c) and the two payload-alone
baselines: the payload driving itself with a DRL policy (``payload_drl``) and the payload
exerting a social force (``payload_sf``)."""

from __future__ import annotations

from pathlib import Path

from escort_sim.config import SimConfig, flatten

from .experiment import Context, Experiment, Settings
from .points import EvalPoint
from .rows import (breach_diff, breach_mean, missing_row, pooled_rate, rate, rate_diff, row)

STATIC_TEAMS = (1, 2, 3, 4, 5)
DRL_TEAMS = {1: "drl1", 2: "drl2", 3: "drl3"}


def point(controller: str, escorts: int, obstacles: int, s: Settings, episodes: int | None = None,
          **overrides) -> EvalPoint:
    """An :class:`EvalPoint` at the run's seed; overrides equal to the default config are dropped
    (so ``fluctuation_std=0`` is the same point, and cache file, as the plain one)."""
    flat = flatten(SimConfig())
    kept = tuple(sorted((k, v) for k, v in overrides.items() if flat.get(k, object()) != v))
    return EvalPoint(controller, escorts, obstacles, episodes or s.episodes, s.seed, kept)


def series_points(s: Settings) -> dict[str, list[EvalPoint]]:
    """Every curve of Fig. 3, by label, one point per density."""
    out: dict[str, list[EvalPoint]] = {
        "payload alone, straight line (none)": [point("none", 0, n, s) for n in s.densities],
        "payload alone, DRL (payload_drl)": [point("payload", 0, n, s) for n in s.densities],
        "payload alone, social force (payload_sf)": [point("none", 0, n, s, **{"payload.social_force": True})
                                                     for n in s.densities],
    }
    for k in STATIC_TEAMS:
        out[f"static {k}"] = [point("static", k, n, s) for n in s.densities]
    for k, name in DRL_TEAMS.items():
        out[f"DRL {k}"] = [point(name, k, n, s) for n in s.densities]
    for k in DRL_TEAMS:
        out[f"interceptor {k}"] = [point("interceptor", k, n, s) for n in s.densities]
    return out


INTERCEPTOR_NOTE = ("`interceptor k` is the privileged controller the policies were distilled from (it reads the "
                    "true positions and velocities; docs/model.md): a reference for what k escorts can do in this "
                    "world, not a paper curve.")


def curve(ctx: Context, pts: list[EvalPoint]) -> list[dict]:
    rows = []
    for p in pts:
        res = ctx.result(p)
        if res is None:
            continue
        sr, lo, hi = rate(res)
        b, blo, bhi = breach_mean(res)
        rows.append({"obstacles": p.obstacles, "success": sr, "success_ci": [lo, hi], "breach": b,
                     "breach_ci": [blo, bhi], "episodes": res["summary"]["episodes"]})
    return rows


def at(ctx: Context, pts: list[EvalPoint], n: int):
    for p in pts:
        if p.obstacles == n:
            return ctx.result(p), p
    return None, None


def missing_note(ctx: Context, *pts) -> str:
    msgs = [ctx.missing(p) for p in pts if p is not None and ctx.missing(p)]
    return "; ".join(dict.fromkeys(msgs)) or "point not in this run (density not in --quick's set)"


def success_diff_row(ctx: Context, claim: str, paper: str, paper_value: float | None,
                     first: list[EvalPoint], second: list[EvalPoint], n: int) -> dict:
    """The row "success of ``first`` minus ``second`` at ``n`` obstacles" (missing when either is)."""
    a, pa = at(ctx, first, n)
    b, pb = at(ctx, second, n)
    if a and b:
        return row(claim, paper, paper_value, "rate_pp", *rate_diff(a, b))
    return missing_row(claim, paper.split(" (")[0], missing_note(ctx, pa, pb))


class Density(Experiment):
    name = "density"
    title = "Escort efficacy against obstacle density (Fig. 3 a-c)"
    paper = ("Success rate and cordon breach time from 0 to 90 obstacles. 2 DRL escorts succeed 24% of the "
             "time at 90 obstacles and up to 68% more often than 1; 3 DRL escorts are comparable to 5 static "
             "ones; DRL escorts reduce breach time against static ones below saturation.")
    method = ("One point per (controller, team, density), each the episodes of `escort-eval` at seed 2. "
              "`none` is the payload driving straight with no escort -- not the paper's payload DRL curve, "
              "which is `payload_drl`. Breach differences are paired per episode (same seeds).")

    def tasks(self, s: Settings) -> list:
        return [p for pts in series_points(s).values() for p in pts]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        sp = series_points(s)
        series = {label: curve(ctx, pts) for label, pts in sp.items()}
        rows = []
        r, p = at(ctx, sp["DRL 2"], 90)
        rows.append(row("2 DRL escorts, 90 obstacles: success", "24%", 0.24, "rate", *rate(r))
                    if r else missing_row("2 DRL escorts, 90 obstacles: success", "24%", missing_note(ctx, p)))
        best = None
        for n in s.densities:
            a, pa = at(ctx, sp["DRL 2"], n)
            b, pb = at(ctx, sp["DRL 1"], n)
            if a and b:
                d = rate_diff(a, b)
                if best is None or d[0] > best[1][0]:
                    best = (n, d)
        claim = "2 vs 1 DRL escorts: largest success gain over densities"
        rows.append(row(claim, "+68 pp", 0.68, "rate_pp", *best[1], note=f"at {best[0]} obstacles")
                    if best else missing_row(claim, "+68 pp", missing_note(ctx, *sp["DRL 2"])))
        for n in (50, 90):
            rows.append(success_diff_row(ctx, f"3 DRL minus 5 static escorts, {n} obstacles: success",
                                         "≈ 0 (comparable)", 0.0, sp["DRL 3"], sp["static 5"], n))
        for k in (1, 2, 3):
            a, pa = at(ctx, sp[f"static {k}"], 50)
            b, pb = at(ctx, sp[f"DRL {k}"], 50)
            claim = f"breach time, static {k} minus DRL {k}, 50 obstacles"
            rows.append(row(claim, "> 0 (DRL better)", 0.0, "pct_pp", *breach_diff(a, b), kind="above")
                        if a and b else missing_row(claim, "> 0", missing_note(ctx, pa, pb)))
        notes = [INTERCEPTOR_NOTE]
        ib, best_i = at(ctx, sp["interceptor 2"], 90)[0], None
        for n in s.densities:
            a, b = at(ctx, sp["interceptor 2"], n)[0], at(ctx, sp["interceptor 1"], n)[0]
            if a and b:
                d = rate_diff(a, b)
                if best_i is None or d[0] > best_i[1][0]:
                    best_i = (n, d)
        if ib:
            sr = rate(ib)
            above = (" The paper's 24% lies above that interval: in our world two escorts that see the true "
                     "positions and velocities do not reach it either, so the 90-obstacle crowd here is harder for "
                     "two escorts than the paper's, and the row's gap is not the learned policy's alone."
                     if sr[2] < 0.24 else "")
            notes.append(f"Measured reference for the 2-escort rows: the privileged 2-escort interceptor succeeds "
                         f"{100 * sr[0]:.0f}% ({100 * sr[1]:.0f}-{100 * sr[2]:.0f}%) at 90 obstacles"
                         + (f"; its largest gain over 1 interceptor escort is {100 * best_i[1][0]:+.0f} pp at "
                            f"{best_i[0]} obstacles" if best_i else "") + "." + above)
        return {"rows": rows, "series": series, "densities": list(s.densities), "notes": notes}

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        from .figures import density_figures

        return density_figures(entry, out_dir)


class PayloadDRL(Experiment):
    name = "payload_drl"
    title = "The payload alone with a DRL obstacle-avoidance policy (Fig. 3a)"
    paper = ("A payload trained to avoid the obstacles itself (0 escorts, payload (DRL)): success plummets to "
             "2% above 20 obstacles; a single DRL escort (payload driving straight) adds 31% at 30 obstacles.")
    method = ("`models/payload_drl.pt`: the payload's own velocity (<= 0.25 m/s, heading free) from its own "
              "3-step, 512-beam LiDAR (docs/model.md, payload.control=policy): a DAgger clone of driving straight "
              "at the goal, then escort-train's PPO fine-tune. "
              "Above 20 obstacles: successes pooled over the densities 30-90 (Wilson interval).")

    def tasks(self, s: Settings) -> list:
        sp = series_points(s)
        return (sp["payload alone, DRL (payload_drl)"] + sp["payload alone, straight line (none)"]
                + [p for p in sp["DRL 1"] if p.obstacles == 30])

    def analyse(self, s: Settings, ctx: Context) -> dict:
        sp = series_points(s)
        drl = sp["payload alone, DRL (payload_drl)"]
        straight = sp["payload alone, straight line (none)"]
        rows = []
        for pts, claim, paper, val in ((drl, "payload DRL, above 20 obstacles: success", "≈ 2%", 0.02),
                                       (straight, "diagnostic: payload driving straight (`none`), above 20 "
                                                  "obstacles: success", "–", None)):
            done = [p for p in pts if p.obstacles > 20 and ctx.result(p)]
            rows.append(row(claim, paper, val, "rate", *pooled_rate([ctx.result(p) for p in done]),
                            note=f"pooled over {sorted(p.obstacles for p in done)} obstacles")
                        if done else missing_row(claim, paper, missing_note(ctx, *pts)))
        rows.append(success_diff_row(ctx, "1 DRL escort minus payload DRL, 30 obstacles: success", "+31 pp", 0.31,
                                     sp["DRL 1"], drl, 30))
        notes = []
        pairs = [(p.obstacles, ctx.result(p), ctx.result(q)) for p, q in zip(drl, straight)
                 if 0 < p.obstacles <= 50 and ctx.result(p) and ctx.result(q)]
        if pairs:
            worse = sum(rate_diff(a, b)[0] < 0 for _, a, b in pairs)
            notes.append(
                "Measured against the payload that does not avoid at all (driving straight, `none`), same "
                "episodes: " + ", ".join(f"{n} obstacles {100 * rate(a)[0]:.0f}% vs {100 * rate(b)[0]:.0f}%"
                                         for n, a, b in pairs)
                + f" (payload DRL vs straight; DRL lower at {worse} of {len(pairs)} densities). "
                "Where the learned payload is below the straight line, the payload-DRL row measures the policy "
                "(its recipe: docs/model.md, \"The payload driving itself\"), not the task; the straight-driving payload's pooled success "
                "above 20 obstacles is the diagnostic row.")
        one, _ = at(ctx, sp["DRL 1"], 30)
        own, _ = at(ctx, drl, 30)
        if one and own:
            notes.append(
                f"The gain's two terms at 30 obstacles, same episodes: 1 DRL escort {100 * rate(one)[0]:.0f}%, "
                f"payload DRL {100 * rate(own)[0]:.0f}%. The paper's +31 pp sits on a payload DRL of about 2% "
                "there (its curve above 20 obstacles), i.e. one escort at about a third; a payload policy that "
                "does as well as driving straight leaves the escort less to add.")
        return {"rows": rows, "notes": notes,
                "series": {"payload DRL": curve(ctx, drl), "payload straight (none)": curve(ctx, straight)}}


class PayloadSF(Experiment):
    name = "payload_sf"
    title = "The payload exerting a social force itself (no escorts)"
    paper = ("\"In this scenario, the success rate is nearly as good as to having 3 deep RL escorts protect a "
             "payload that exerts no forces (results not shown).\"")
    method = ("`payload.social_force=true`: the payload repels obstacles like an escort does "
              "(docs/model.md), drives straight, no escorts; compared with 3 DRL escorts at each density.")

    def tasks(self, s: Settings) -> list:
        sp = series_points(s)
        return sp["payload alone, social force (payload_sf)"] + sp["DRL 3"] + sp["static 5"]

    def analyse(self, s: Settings, ctx: Context) -> dict:
        sp = series_points(s)
        rows = []
        sf = sp["payload alone, social force (payload_sf)"]
        for n in (30, 50, 90):
            rows.append(success_diff_row(ctx, f"payload social force minus 3 DRL escorts, {n} obstacles: success",
                                         "≈ 0 (nearly as good)", 0.0, sf, sp["DRL 3"], n))
        for n in (30, 50, 90):
            rows.append(success_diff_row(ctx, f"diagnostic: payload social force minus 5 static escorts, {n} "
                                         "obstacles: success", "–", None, sf, sp["static 5"], n))
        notes = ["The paper finds 3 DRL escorts comparable to 5 static ones (Fig. 3b); the diagnostic rows compare "
                 "the payload's own social force with 5 static escorts, the paper's equal of its 3 DRL escorts."]
        parts, sf_like_static, drl_above_static = [], [], []
        for n in (30, 50, 90):
            a, b, c = (at(ctx, sp[k], n)[0] for k in ("payload alone, social force (payload_sf)", "static 5",
                                                          "DRL 3"))
            if a and b and c:
                parts.append(f"{n} obstacles: payload social force {100 * rate(a)[0]:.0f}%, 5 static "
                             f"{100 * rate(b)[0]:.0f}%, 3 DRL {100 * rate(c)[0]:.0f}%")
                _, lo, hi = rate_diff(a, b)
                sf_like_static.append(lo <= 0.0 <= hi)
                drl_above_static.append(rate_diff(c, b)[1] > 0.0)
        if parts:
            notes.append(
                "Measured decomposition (same episodes): " + "; ".join(parts) + ". The payload's own social force "
                + ("does as well as 5 static escorts at every density (each diagnostic interval contains 0)"
                   if all(sf_like_static) else
                   f"matches 5 static escorts at {sum(sf_like_static)} of {len(parts)} densities")
                + ", and 3 DRL escorts beat 5 static ones (interval above 0) at "
                + f"{sum(drl_above_static)} of {len(parts)} densities, where the paper has them comparable: "
                "with the paper's chain payload social force ≈ 3 DRL ≈ 5 static, a worse row here says that our "
                "3 DRL escorts are stronger than the paper's, not that the payload's social force is weaker.")
        return {"rows": rows, "notes": notes,
                "series": {"payload social force": curve(ctx, sp["payload alone, social force (payload_sf)"]),
                           "DRL 3": curve(ctx, sp["DRL 3"])}}
