"""The demo's HTML report: augmented frames beside their references, the estimates over time
against the truth, the errors, and the timings.

One self-contained folder: ``report.html`` refers to PNGs by relative paths (the replay's and
the plots written here), so the folder can be copied or served as is. A small script marks
``<body data-images="N/M">`` once the page has loaded, with how many of its images decoded
(the headless-browser test reads it).
"""

from __future__ import annotations

import csv
import html
import os
from pathlib import Path

import numpy as np

from ibl_dr.core.io import write_figure, write_text_atomic


def _read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r["status"] == "ok"]


def _f(r: dict, k: str) -> float:
    v = r.get(k, "")
    return float(v) if v not in ("", None) else np.nan


def _luma(r: dict, q: str) -> float:
    """Rec. 709 luminance of an RGB quantity ``q`` of a CSV row."""
    return 0.2126 * _f(r, f"{q}_r") + 0.7152 * _f(r, f"{q}_g") + 0.0722 * _f(r, f"{q}_b")


def lighting_plot(path: Path, rows: list[dict]) -> None:
    """``Pa`` and ``Pd`` (luminance) over time, estimated (±σ) against the truth; frames the
    estimate called sun-hidden shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    t = pd.to_datetime([r["time_utc"] for r in rows], format="ISO8601")
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, q in zip(axes, ("Pa", "Pd"), strict=True):
        est = np.array([_luma(r, q) for r in rows])
        sig = np.array([_luma(r, f"{q}_sigma") for r in rows])
        true = np.array([_luma(r, f"{q}_true") for r in rows])
        ax.plot(t, true, "k-", lw=1.2, label=f"{q} true")
        colour = "tab:blue" if q == "Pa" else "tab:orange"
        yerr = np.where(np.isfinite(sig), sig, 0)
        ax.errorbar(t, est, yerr=yerr, fmt="o", ms=3, color=colour, label=f"{q} estimated")
        hidden = np.array([r["sun_visible"] == "false" for r in rows])
        for ti, h in zip(t, hidden, strict=True):
            if h:
                ax.axvspan(ti - pd.Timedelta(seconds=30), ti + pd.Timedelta(seconds=30),
                           color="0.85", lw=0)  # fmt: skip
        ax.set_ylabel(f"{q} (luminance, W m⁻²)")
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    axes[0].set_title("Lighting estimated from each frame against the truth "
                      "(grey: frames the estimate calls sun-hidden)", fontsize=9)  # fmt: skip
    axes[1].set_xlabel("time (UTC)")
    fig.autofmt_xdate()
    fig.tight_layout()
    write_figure(path, fig)


def error_plot(path: Path, rows: list[dict]) -> None:
    """Relative errors of ``Pa`` and ``Pd`` per frame (worst channel), filtered and raw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    t = pd.to_datetime([r["time_utc"] for r in rows], format="ISO8601")
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for k, c, ls in (("Pa_rel_error", "tab:blue", "-"), ("Pd_rel_error", "tab:orange", "-"),
                     ("Pa_raw_rel_error", "tab:blue", ":"),
                     ("Pd_raw_rel_error", "tab:orange", ":")):  # fmt: skip
        v = 100 * np.array([_f(r, k) for r in rows])
        ax.plot(t, v, ls, color=c, marker="o", ms=2.5, label=k.replace("_rel_error", "")
                .replace("_raw", " (one frame)"))  # fmt: skip
    ax.axhline(2.0, color="k", lw=0.6, ls="--", label="2 %")
    ax.set_ylabel("relative error (%)")
    ax.set_xlabel("time (UTC)")
    ax.legend(fontsize=7, ncol=5)
    ax.grid(alpha=0.3)
    fig.autofmt_xdate()
    fig.tight_layout()
    write_figure(path, fig)


def _table(header: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _src(p: Path) -> str:
    """A relative path as an attribute value (URL separators, HTML-escaped)."""
    return html.escape(p.as_posix(), quote=True)


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.2f} %"


def _num(x, f="{:.2f}") -> str:
    return "—" if x is None else f.format(x)


_STYLE = """
body { font-family: sans-serif; margin: 1.5em; max-width: 1400px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
.row { display: flex; gap: 0.5em; flex-wrap: wrap; margin-bottom: 1em; }
.row figure { margin: 0; } figcaption { font-size: 0.8em; }
img { max-width: 100%; }
"""

_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) {
    if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++;
  }
  document.body.setAttribute('data-images', ok + '/' + imgs.length);
});
"""


def write_report(out: Path, *, replay_dir: Path, summary: dict, timings: dict, meta: dict) -> Path:
    """``out/report.html`` for the replay in ``replay_dir`` (its ``replay.csv``, PNGs and
    evaluation images; paths relative to ``out``), with the replay ``summary``, the demo's
    stage ``timings`` (s) and ``meta`` (scene, machine, command, sequence description)."""

    out = Path(out)
    rows = _read_rows(replay_dir / "replay.csv")
    lighting_plot(out / "lighting.png", rows)
    error_plot(out / "errors.png", rows)
    rel = Path(os.path.relpath(Path(replay_dir).resolve(), out.resolve()))
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>ibl_dr demo — {html.escape(meta['scene'])}</title>",
        f"<style>{_STYLE}</style><script>{_SCRIPT}</script></head><body>",
        f"<h1>ibl_dr demo: {html.escape(meta['scene'])}</h1>",
        f"<p>Made by <code>{html.escape(meta['command'])}</code> on {html.escape(meta['machine'])}"
        f" in {sum(timings.values()) / 60:.1f} min. Sequence: {html.escape(meta['sequence'])}.</p>",
        "<h2>Timings</h2>",
        _table(["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in timings.items()]),
        "<h2>Replay</h2>",
        _table(["", "value"], _replay_rows(summary)),
        "<h3>Median ms per frame and stage</h3>",
        _table(["stage", "ms"], [[k, _num(v, "{:.1f}")] for k, v in summary["ms_median"].items()]),
        "<h2>Lighting over the sequence</h2>",
        "<img src='lighting.png' alt='Pa and Pd over time'>",
        "<img src='errors.png' alt='Pa and Pd errors over time'>",
        "<h2>Augmented frames against path-traced references</h2>",
        "<p>Reference: differential rendering (Debevec 1998, ratio form) in Mitsuba under the "
        "frame's true lighting, composited over the same camera frame; ΔE2000 of the display "
        "images (heat map 0–5).</p>",
        *_evaluation_parts(summary.get("evaluation", []), rel),
        *_frame_parts(Path(replay_dir), rel),
        "</body></html>\n",
    ]
    f = out / "report.html"
    write_text_atomic(f, "\n".join(parts))
    return f


def _replay_rows(summary: dict) -> list[list]:
    """The replay table's rows: frames, fps, rebuilds, errors, cloud frames."""
    s, c = summary, summary["cloud_frames"]
    rebuilds = s["sun_map_rebuilds"]
    return [
        ["frames processed / skipped / dropped",
         f"{s['processed']} / {len(s['skipped'])} / {s['dropped']}"],
        ["frames per second (all, with the per-sun map rebuilds)", _num(s["fps"])],
        ["frames per second while the sun maps hold", _num(s["fps_steady"])],
        ["per-sun map rebuilds (sharp / smooth)", f"{rebuilds['sharp']} / {rebuilds['smooth']}"],
        ["Pa error, median / 95th percentile (filtered)",
         f"{_pct(s['Pa_rel_error_median'])} / {_pct(s['Pa_rel_error_p95'])}"],
        ["Pd error, median / 95th percentile (filtered, sun out)",
         f"{_pct(s['Pd_rel_error_median'])} / {_pct(s['Pd_rel_error_p95'])}"],
        ["Pa / Pd error, median, one frame alone",
         f"{_pct(s['Pa_raw_rel_error_median'])} / {_pct(s['Pd_raw_rel_error_median'])}"],
        ["cloud frames (truth sun_scale < 0.3) / flagged sun-hidden / agree",
         f"{c['truth_cloudy']} / {c['flagged']} / {c['agree']} of {c['frames']}"],
        ["true sun_scale: largest flagged sun-hidden / smallest called sunny",
         f"{_num(c.get('flagged_true_sun_scale_max'))} / "
         f"{_num(c.get('visible_true_sun_scale_min'))}"],
    ]  # fmt: skip


def _evaluation_parts(ev: list[dict], rel: Path) -> list[str]:
    """The evaluated frames' table and, per frame, its three images in a row."""
    parts = []
    if ev:
        parts.append(_table(
            ["frame", "time (UTC)", "sun_scale", "ΔE2000 object", "ΔE2000 shadow",
             "reference spp"],
            [[e["index"], e["time_utc"], f"{e['sun_scale']:.2f}", _num(e["object_delta_e2000"]),
              _num(e["shadow_delta_e2000"]), e["reference_spp"]] for e in ev],
        ))  # fmt: skip
    for e in ev:
        figs = "".join(
            f"<figure><img src='{_src(rel / e['images'][n])}' alt='{n} {e['index']}' width='420'>"
            f"<figcaption>{n}, frame {e['index']}</figcaption></figure>"
            for n in ("augmented", "reference", "delta_e")
        )
        parts.append(f"<div class='row'>{figs}</div>")
    return parts


def _frame_parts(replay_dir: Path, rel: Path) -> list[str]:
    """The strip of replayed frames and the link to the video."""
    parts = []
    pngs = sorted((replay_dir / "frames").glob("*.png"))
    if pngs:
        parts.append("<h2>Replayed frames</h2><div class='row'>")
        parts += [
            f"<figure><img src='{_src(rel / 'frames' / p.name)}' alt='frame {p.stem}' width='320'>"
            f"<figcaption>frame {int(p.stem)}</figcaption></figure>"
            for p in pngs
        ]
        parts.append("</div>")
    if (replay_dir / "replay.mp4").is_file():
        href = _src(rel / "replay.mp4")
        parts.append(f"<p>Video of the whole replay: <a href='{href}'>replay.mp4</a></p>")
    return parts
