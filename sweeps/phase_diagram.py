"""Phase diagrams: transition sequence and final shape over field strength and pulse width.

For unipolar UP(w) and bipolar BP(w, w) pulses at the seed's parameters
(nu = 0.9, chi = 0.01, sigma_r = 0.1, lam = 1, stress-free prolate start,
t_end = 44), maps over beta and w / t_m (t_m = 10.5):

* sweeps/results/phase_up.nc, phase_bp.nc: the sweep files (jaxves.sweep;
  ``jaxves.io.as_grid`` gives (beta, width) arrays);
* sweeps/results/phase_up.png, phase_bp.png: categorical maps of the sequence
  of the total-height aspect ratio and of the final shape (failed members black);
* a validation of the resolution: ~12 points per pulse type, half of them on
  the boundaries of the map, the others spread over it, rerun at a finer
  resolution (default n = 32, dt = 0.025; optionally at further candidate
  resolutions), saved as phase_<type>_check_n<N>_dt<DT>.nc;
* the members that stop on a map, or complete through a shape sharpened to about
  one node spacing (``peak_resolution`` above ``jaxves.integrate.SHARPENED_LIMIT``:
  under-resolved), rerun at n = 32, 48, 64 in turn (``--refine``,
  ``jaxves.sweep.refine_stops``) until each completes unsharpened or its stop
  converges (an event of the model, its own category): phase_<type>_refined.png
  and the refinement table;
* sweeps/results/phase_summary.md and phase_summary.json: counts, timings and
  the agreement table.

    python sweeps/phase_diagram.py                         # defaults: 24 x 24 per pulse, n = 24, dt = 0.05
    python sweeps/phase_diagram.py --nbeta 8 --nwidth 8 --tag _pilot --candidates 16:0.2 24:0.1
    python sweeps/phase_diagram.py --pulses bp --rtol 1e-6 --dt 0.5 --tag _adaptive   # error-controlled steps

Resumable: rerunning the same command continues the sweep files.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

import jax
import numpy as np

import jaxves
from jaxves import plot, runtime, sweep
from jaxves.io import load_sweep

jax.config.update("jax_enable_x64", True)
# One host device per core ($JAXVES_HOST_DEVICES; 1 keeps one), so that jaxves.sweep shards every chunk over
# the cores (2.4x the serial throughput on this 2-core machine, benchmarks/results/sweep.md).
runtime.use_host_devices()

HERE = os.path.dirname(os.path.abspath(__file__))


def parse_resolution(text: str):
    n, dt = text.split(":")
    return int(n), float(dt)


def categories(ds):
    seq = np.asarray(ds["sequence"].values, dtype=object)
    kind = np.asarray(ds["final_kind"].values, dtype=object)
    failed = np.asarray(ds["status"].values) != 0
    return np.where(failed, "failed", seq + "/" + kind)


def pick_check_points(ds, k: int, n_failed: int = 2):
    """Member indices of the validation subset, and why each was picked.

    Among members that completed at the map resolution: ceil((k - f)/2) on the
    boundaries between categories (a 4-neighbour with another category), the
    rest spread over the map; plus f = min(n_failed, #failed) members that
    failed at the map resolution (does the finer one complete there?). The
    zero-width column (no field at all) is left out. Farthest-point sampling in
    the normalised (beta, width) index plane spreads the points over the diagram.
    Returns (members, reasons) with reasons 'boundary' / 'interior' / 'failed'.
    """
    shape = tuple(json.loads(ds.attrs["grid_shape"]))  # (beta, width): the grid's order
    cat = categories(ds).reshape(shape)
    width_ax = np.asarray(ds.attrs["grid_width"], dtype=float).reshape(-1)
    ok = cat != "failed"
    boundary = np.zeros(shape, bool)
    for sl_a, sl_b in (((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
                       ((slice(None), slice(1, None)), (slice(None), slice(None, -1)))):
        differ = (cat[sl_a] != cat[sl_b]) & ok[sl_a] & ok[sl_b]
        boundary[sl_a] |= differ
        boundary[sl_b] |= differ
    bi, wi = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    valid = width_ax[wi] > 0
    coords = np.stack([bi / max(shape[0] - 1, 1), wi / max(shape[1] - 1, 1)], axis=-1)

    def farthest(mask, count, chosen):
        cand = np.argwhere(mask)
        picked = []
        for _ in range(min(count, len(cand))):
            xy = coords[cand[:, 0], cand[:, 1]]
            ref = [coords[c] for c in chosen + picked]
            if ref:
                d = np.min(np.linalg.norm(xy[:, None, :] - np.asarray(ref)[None], axis=-1), axis=1)
            else:
                d = -np.linalg.norm(xy - 0.5, axis=-1)  # start next to the centre
            picked.append(tuple(int(x) for x in cand[int(np.argmax(d))]))
        return picked

    f = min(n_failed, int(np.sum(~ok & valid)))
    on_boundary = farthest(boundary & valid, (k - f + 1) // 2, [])
    interior = farthest(~boundary & ok & valid, k - f - len(on_boundary), on_boundary)
    failed = farthest(~ok & valid, k - len(on_boundary) - len(interior), on_boundary + interior)
    points = on_boundary + interior + failed
    reasons = ["boundary"] * len(on_boundary) + ["interior"] * len(interior) + ["failed"] * len(failed)
    return [int(np.ravel_multi_index(p, shape)) for p in points], reasons


def computed_seconds(ds) -> float:
    """Wall seconds the sweep file took to compute, from its 'created' and 'updated' stamps (a resumed,
    finished file keeps them: rerunning the script reports the original run's time)."""
    stamps = [datetime.datetime.fromisoformat(ds.attrs[k]) for k in ("created", "updated")]
    return (stamps[1] - stamps[0]).total_seconds()


def figure(ds, label, t_m, path):
    n, dt, rtol = ds.attrs["numerics_n"], ds.attrs["numerics_dt"], float(ds.attrs.get("numerics_rtol", 0.0))
    steps = f"rtol = {rtol:g}" if rtol else f"dt = {dt}"
    plot.pulse_phase_maps(ds, label, t_m, title=f"nu = 0.9, chi = 0.01, sigma_r = 0.1, lam = 1, stress-free prolate "
                                                 f"start; n = {n}, {steps}").savefig(path, dpi=150)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pulses", nargs="+", choices=tuple(sweep.PULSE_FAMILIES), default=list(sweep.PULSE_FAMILIES))
    p.add_argument("--nbeta", type=int, default=sweep.MAP_POINTS)
    p.add_argument("--nwidth", type=int, default=sweep.MAP_POINTS)
    p.add_argument("--beta-range", nargs=2, type=float, default=sweep.MAP_BETA)
    p.add_argument("--width-range-tm", nargs=2, type=float, default=sweep.MAP_WIDTH_TM,
                   help="width range in units of t_m")
    p.add_argument("--n", type=int, default=sweep.MAP_N)
    p.add_argument("--dt", type=float, default=sweep.MAP_DT)
    p.add_argument("--t-end", type=float, default=sweep.MAP_T_END)
    p.add_argument("--rtol", type=float, default=0.0,
                   help="error-controlled steps (rtol = atol; --dt is then the largest step); 0: fixed steps of --dt")
    p.add_argument("--check", type=parse_resolution, default=(32, 0.025), help="reference resolution N:DT")
    p.add_argument("--candidates", type=parse_resolution, nargs="*", default=[],
                   help="further resolutions N:DT evaluated on the check points")
    p.add_argument("--check-points", type=int, default=12)
    p.add_argument("--refine", type=parse_resolution, nargs="*", default=[(32, 0.025), (48, 0.0125), (64, 0.00625)],
                   help="finer resolutions N:DT at which the members that stop on the map are rerun in turn")
    p.add_argument("--stop-tolerance", type=float, default=0.05,
                   help="stop times at two successive refinements within this: a converged stop")
    p.add_argument("--no-check", action="store_true")
    p.add_argument("--chunk-size", type=int, default=None)
    p.add_argument("--out-dir", default=os.path.join(HERE, "results"))
    p.add_argument("--tag", default="", help="suffix of the output names (e.g. _pilot)")
    args = p.parse_args(argv)

    os.makedirs(args.out_dir, exist_ok=True)
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1, lam=1.0)
    t_m = float(physics.t_m)
    grid = {"beta": np.linspace(*args.beta_range, args.nbeta),
            "width": np.linspace(args.width_range_tm[0] * t_m, args.width_range_tm[1] * t_m, args.nwidth)}
    numerics = jaxves.Numerics(n=args.n, dt=args.dt, rtol=args.rtol, atol=args.rtol or 1e-6)
    summary = dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
                   cpu_count=os.cpu_count(), command="python sweeps/phase_diagram.py " + " ".join(sys.argv[1:] if argv is None else argv),
                   physics=dict(nu=0.9, chi=0.01, sigma_r=0.1, lam=1.0, t_m=t_m), t_end=args.t_end,
                   resolution=dict(n=args.n, dt=args.dt, rtol=args.rtol), grid=dict(nbeta=args.nbeta, nwidth=args.nwidth,
                                                                    beta=list(args.beta_range),
                                                                    width_over_tm=list(args.width_range_tm)),
                   pulses={})
    for key in args.pulses:
        label, make_pulse = sweep.PULSE_FAMILIES[key]
        out = os.path.join(args.out_dir, f"phase_{key}{args.tag}.nc")
        ds = sweep.run_sweep(physics, make_pulse, grid, args.t_end, numerics, out, chunk_size=args.chunk_size,
                             progress=True, attrs={"pulse_type": key, "pulse_label": label})
        t_map = computed_seconds(ds)
        png = os.path.join(args.out_dir, f"phase_{key}{args.tag}.png")
        figure(ds, label, t_m, png)
        seqs, counts = np.unique(categories(ds).astype(str), return_counts=True)
        root = os.path.dirname(HERE)
        entry = dict(label=label, file=os.path.relpath(out, root), figure=os.path.relpath(png, root),
                     members=int(ds.sizes["member"]), seconds=round(t_map, 1),
                     failed=int(np.sum(ds["status"].values != 0)),
                     sharpened=int(np.sum(sweep.needs_refinement(ds) & (ds["status"].values == 0))),
                     categories={s: int(c) for s, c in zip(seqs, counts)},
                     max_area_drift=float(np.nanmax(ds["area_drift"].values)),
                     max_volume_drift=float(np.nanmax(ds["volume_drift"].values)))
        print(f"{label}: {entry['members']} members in {t_map:.0f} s; {entry['categories']}", flush=True)
        if args.refine and (entry["failed"] or entry["sharpened"]):
            refine_files = []

            def refine_path(k, num):
                refine_files.append(os.path.join(args.out_dir, f"phase_{key}{args.tag}_refine_n{num.n}_dt{num.dt:g}.nc"))
                return refine_files[-1]

            refined = sweep.refine_stops(
                ds, physics, make_pulse, args.t_end, [jaxves.Numerics(n=n, dt=dt) for n, dt in args.refine],
                refine_path,
                tolerance=args.stop_tolerance, progress=True)
            both = sweep.with_refinements(ds, refined)
            png_refined = os.path.join(args.out_dir, f"phase_{key}{args.tag}_refined.png")
            figure(both, label + " (stops refined)", t_m, png_refined)
            seqs, counts = np.unique(categories(both).astype(str), return_counts=True)
            entry["refined"] = dict(
                levels=[f"n={n}, dt={dt:g}" for n, dt in args.refine], tolerance=args.stop_tolerance,
                seconds=round(sum(computed_seconds(load_sweep(f)) for f in refine_files), 1), figure=os.path.relpath(png_refined, root),
                categories={s: int(c) for s, c in zip(seqs, counts)},
                members=[dict(beta=float(ds["beta"][i]), width_over_tm=float(ds["width"][i]) / t_m, **r)
                         for i, r in refined.items()])
            print(f"{label}: stops refined: {entry['refined']['categories']}", flush=True)
        if not args.no_check:
            members, reasons = pick_check_points(ds, args.check_points)
            points = {"beta": ds["beta"].values[members], "width": ds["width"].values[members]}
            checks = {}
            for (n, dt) in [tuple(args.check)] + [tuple(c) for c in args.candidates]:
                path = os.path.join(args.out_dir, f"phase_{key}{args.tag}_check_n{n}_dt{dt:g}.nc")
                other = sweep.run_points(physics, make_pulse, points, args.t_end, jaxves.Numerics(n=n, dt=dt), path, progress=True)
                checks[f"n={n}, dt={dt:g}"] = dict(ds=other, seconds=round(computed_seconds(other), 1))
            ref_name = f"n={args.check[0]}, dt={args.check[1]:g}"
            rows = []
            for j, i in enumerate(members):
                row = dict(beta=float(ds["beta"][i]), width=float(ds["width"][i]),
                           width_over_tm=float(ds["width"][i]) / t_m, picked=reasons[j],
                           sequence=str(ds["sequence"][i].values), final_kind=str(ds["final_kind"][i].values),
                           status=int(ds["status"][i]), min_aspect_ratio=float(ds["min_aspect_ratio"][i]),
                           final_aspect_ratio=float(ds["final_aspect_ratio"][i]))
                for name, c in checks.items():
                    o = c["ds"]
                    row[name] = dict(sequence=str(o["sequence"][j].values), final_kind=str(o["final_kind"][j].values),
                                     status=int(o["status"][j]), min_aspect_ratio=float(o["min_aspect_ratio"][j]),
                                     final_aspect_ratio=float(o["final_aspect_ratio"][j]))
                rows.append(row)

            def compare(get):
                """Agreement of (sequence, final shape) with the reference where both completed."""
                both = agree_n = one_failed = both_failed = 0
                for r in rows:
                    mine, ref_ = get(r), r[ref_name]
                    if mine["status"] == 0 and ref_["status"] == 0:
                        both += 1
                        agree_n += (mine["sequence"], mine["final_kind"]) == (ref_["sequence"], ref_["final_kind"])
                    elif mine["status"] != 0 and ref_["status"] != 0:
                        both_failed += 1
                    else:
                        one_failed += 1
                return dict(agree=agree_n, both_completed=both, one_failed=one_failed, both_failed=both_failed)

            agree = {f"n={args.n}, dt={args.dt:g} (map)": compare(lambda r: r)}
            for name in checks:
                if name != ref_name:
                    agree[name] = compare(lambda r, name=name: r[name])
            entry["check"] = dict(reference=ref_name, points=rows, agreement=agree, n_points=len(rows),
                                  seconds={k: c["seconds"] for k, c in checks.items()})
            print(f"{label}: agreement with {ref_name} on {len(rows)} points: {agree}", flush=True)
        entry["failed_at"] = [dict(beta=float(ds["beta"][i]), width_over_tm=float(ds["width"][i]) / t_m,
                                   status=int(ds["status"][i]), fail_time=float(ds["fail_time"][i]))
                              for i in np.nonzero(ds["status"].values != 0)[0]]
        summary["pulses"][key] = entry
    summary["total_seconds"] = round(sum(e["seconds"] + e.get("refined", {}).get("seconds", 0.0)
                                         + sum(e.get("check", {}).get("seconds", {}).values())
                                         for e in summary["pulses"].values()), 1)
    with open(os.path.join(args.out_dir, f"phase_summary{args.tag}.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(args.out_dir, f"phase_summary{args.tag}.md"), "w") as f:
        f.write(markdown(summary))
    print(f"total {summary['total_seconds']:.0f} s", flush=True)
    return 0


def markdown(s) -> str:
    lines = [f"# Phase diagrams of UP and BP pulses ({s['date']})", "",
             f"Command: `{s['command']}` on {s['machine']} ({s['cpu_count']} cores, shared), "
             f"computing time of its sweep files {s['total_seconds']:.0f} s (wall, from their created and updated stamps).", "",
             f"Physics: nu = 0.9, chi = 0.01, sigma_r = 0.1, lam = 1, t_m = {s['physics']['t_m']}, stress-free "
             f"prolate start, t_end = {s['t_end']}. Grid: {s['grid']['nbeta']} beta in {s['grid']['beta']} x "
             f"{s['grid']['nwidth']} widths w / t_m in {s['grid']['width_over_tm']}. Resolution of the maps: "
             f"n = {s['resolution']['n']}, " + (f"error-controlled steps rtol = atol = {s['resolution']['rtol']:g} "
                                                 f"(largest step {s['resolution']['dt']})"
                                                 if s['resolution'].get('rtol') else f"dt = {s['resolution']['dt']}")
             + ".", "",
             "Categories are `sequence/final shape` (sequence of the total-height aspect ratio crossing 1, "
             "hysteresis 1e-3; final shape at t_end); `failed` = integrator status != 0.", "",
             "Resolution choice: the pilot of the first version (`sweeps/results/phase_summary_pilot.md`) "
             "compared n = 16 and 24 against n = 32, dt = 0.05: every disagreement was a failed run. The failures "
             "sit within 1.5 time units after a reversal or switch-off of a charged membrane, where the tension is "
             "strongly negative; they are a time-step error (at beta = 2, BP(2 t_m, 2 t_m), n = 24, the area drift "
             "accumulated after the reversal is 9.6e-3, 2.5e-3, 1.8e-4 at dt = 0.1, 0.05, 0.025 with the old "
             "3.8 dt ramp). Graded steps over a fixed window of one time unit after every switch "
             "(`Numerics.switch_window = 1`) and dt = 0.05 complete all 12 BP test pulses with beta up to 4 with "
             "the sequences of dt = 0.025, where dt = 0.1 completes 6 (`benchmarks/results/reversal_steps.md`), "
             "so the maps use n = 24, dt = 0.05.", ""]
    for key, e in s["pulses"].items():
        lines += [f"## {e['label']}", "",
                  f"{e['members']} members in {e['seconds']:.0f} s, {e['failed']} failed, {e.get('sharpened', 0)} "
                  f"completed through a shape sharpened to about one node spacing; max area drift "
                  f"{e['max_area_drift']:.2e}, max volume drift {e['max_volume_drift']:.2e}. Files: `{e['file']}`, "
                  f"`{e['figure']}`.", "", "| category | members |", "|---|---|"]
        lines += [f"| {c} | {k} |" for c, k in e["categories"].items()]
        if e["failed"]:
            ft = [f["fail_time"] - f["width_over_tm"] * s["physics"]["t_m"] for f in e["failed_at"]]
            lines += ["", f"Failed members (integrator status != 0, e.g. 2 = area drift > 1 %): {e['failed']}, "
                          f"at beta >= {min(f['beta'] for f in e['failed_at']):.2f}; failure time minus pulse width: "
                          f"median {np.median(ft):.2f}, range [{min(ft):.2f}, {max(ft):.2f}]."]
        if "refined" in e:
            r = e["refined"]
            lines += ["", f"Stopped and sharpened members rerun at {', '.join(r['levels'])} in turn ({r['seconds']:.0f} s) "
                          f"until each completes unsharpened or stops at the same time (within {r['tolerance']:g}) at two successive of these "
                          f"levels (a converged stop: an event of the model that no resolution passes). Map with the "
                          f"refinements: `{r['figure']}`.", "", "| category | members |", "|---|---|"]
            lines += [f"| {c} | {k} |" for c, k in r["categories"].items()]
            lines += ["", "| beta | w / t_m | outcome | runs: resolution -> status (or sharpened) at t (of the stop "
                          "or the peak) | sequence / shape (at) |",
                      "|---|---|---|---|---|"]
            for m in r["members"]:
                stops = "; ".join(f"{level} -> {st} at {t:.3f}" for level, st, t in m["stops"])
                reached = f"{m.get('sequence', '')} / {m.get('final_kind', '')} ({m.get('level', '')})"
                lines.append(f"| {m['beta']:.3f} | {m['width_over_tm']:.3f} | {m['outcome']} | {stops} | {reached} |")
        if "check" in e:
            c = e["check"]
            lines += ["", f"Validation on {c['n_points']} points against {c['reference']} (seconds: {c['seconds']}): "
                          "the points are on the boundaries between categories (`boundary`), spread over the "
                          "rest of the map (`interior`), or failed at the map resolution (`failed`).", ""]
            for k, v in c["agreement"].items():
                lines.append(f"- {k}: sequence and final shape agree on {v['agree']} of the {v['both_completed']} "
                             f"points where both runs completed; one of the two failed on {v['one_failed']}, both on "
                             f"{v['both_failed']}.")
            names = [k for k in c["points"][0] if k.startswith("n=")]
            head = "| beta | w / t_m | picked | map: seq / shape (min AR) | " + " | ".join(names) + " |"
            lines += ["", head, "|" + "---|" * (4 + len(names))]
            for r in c["points"]:
                def cell(o):
                    text = f"{o['sequence']} / {o['final_kind']} ({o['min_aspect_ratio']:.3f})"
                    if o["status"] != 0:
                        text += f" failed (status {o['status']})"
                    return text

                cells = [f"{r['beta']:.3f}", f"{r['width_over_tm']:.3f}", r["picked"], cell(r)]
                for n in names:
                    o = r[n]
                    same = (o["sequence"], o["final_kind"]) == (r["sequence"], r["final_kind"])
                    both_ok = o["status"] == 0 and r["status"] == 0
                    cells.append(cell(o) + ("" if same or not both_ok else " **differs**"))
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
