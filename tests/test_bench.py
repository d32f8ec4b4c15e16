"""``ibl-dr bench``'s figures: the JSON schema the benchmark issue asks for (the timings
themselves are benchmarks, not tests)."""

import json

from ibl_dr.cli import bench


def test_figures_have_the_json_schema_and_a_markdown_table():
    figs = bench.env_relight(sizes=((8, 16),), repeats=2)
    assert [f.name for f in figs] == [
        "env_relight_16x8",
        "env_copy_16x8",
        "env_relight_over_copy_16x8",
    ]
    rows = json.loads(json.dumps([f.to_json() for f in figs], allow_nan=False))
    for r in rows:
        assert {"name", "value", "unit", "goal", "meets_goal"} <= set(r)
        assert r["value"] > 0
    ratio = rows[2]
    assert isinstance(ratio["meets_goal"], bool) and ratio["goal"]
    # the median of the pairs' ratios, between their quartiles
    q1, q3 = ratio["detail"]["ratio_quartiles"]
    assert ratio["detail"]["pairs"] == 2 and q1 <= ratio["value"] <= q3
    md = bench.markdown(figs)
    assert all(f"| {f.name} |" in md for f in figs)


def test_paired_times_alternate_the_order_after_the_warmup():
    calls = []
    ta, tb = bench.paired_times(
        lambda: calls.append("a"), lambda: calls.append("b"), repeats=4, warmup=1
    )
    assert "".join(calls) == "ab" + "ab" + "ba" + "ab" + "ba"
    assert ta.shape == tb.shape == (4,) and (ta >= 0).all() and (tb >= 0).all()


def test_median_time_runs_warmup_and_repeats():
    calls = []
    t = bench.median_time(lambda: calls.append(1), repeats=5, warmup=2)
    assert len(calls) == 7 and t >= 0


def test_write_makes_json_markdown_and_the_scaling_plot(tmp_path):
    figs = [
        bench.Figure(f"s.per_frame_update_ours_{p}_probes", 0.1 * p**0.3, "ms") for p in (8, 64)
    ] + [bench.Figure(f"s.object_ambient_{v}_vertices", 1e-3 * v, "ms") for v in (10, 100)]
    bench.write(figs, tmp_path, quick=True, seconds=1.0)
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["command"] == "ibl-dr bench --quick" and len(data["figures"]) == 4
    assert "cores" in json.dumps(data["machine"])
    assert (tmp_path / "bench.md").read_text().count("| s.") == 4
    assert (tmp_path / "bench_scaling.png").stat().st_size > 1000
