"""The operation timer behind ``symoden-bench profile``: it sees every operation of a call, with
the right kinds and FLOP counts."""

import torch

from symoden_bench import profiling
from symoden_bench.models.layers import MLP


def test_an_mlp_forward_is_its_products_and_tanhs():
    """A 3 -> 64 -> 64 -> 2 tanh MLP on 2048 points: three addmm (one wide: 64 x 64, two thin),
    two tanh on (2048, 64) tensors (large), and FLOPs 2 * 2048 * (3*64 + 64*64 + 64*2)."""
    torch.manual_seed(0)
    net, x = MLP(3, (64, 64), 2), torch.randn(2048, 3)
    with torch.no_grad():
        p = profiling.op_times(lambda: net(x), repeats=2, warmup=1)
    kinds = p.by_kind()
    assert kinds["wide matmul"][0] == 1
    assert kinds["wide matmul"][2] == 2 * 2048 * 64 * 64
    assert kinds["thin matmul"][0] == 2
    assert kinds["thin matmul"][2] == 2 * 2048 * (3 * 64 + 64 * 2)
    calls = {}
    for (name, _), (n, _) in p.ops.items():
        calls[name] = calls.get(name, 0) + n / p.repeats
    assert calls["addmm"] == 3 and calls["tanh"] == 2
    assert kinds["large other (elementwise, casts, sums)"][0] == 2
    assert abs(sum(s for _, s, _ in kinds.values()) - p.op_s) < 1e-12
    assert 0 < p.op_s and 0 < p.wall_s


def test_profile_of_a_training_update_counts_the_fields_products():
    """One SymODEN update on task 2 (RK4, tau = 3: 12 field evaluations): the M^-1 network's
    300 x 300 layer is in 6 products per evaluation (value and cotangent forward, 2 backward each),
    72 in all; the table names every kind."""
    p = profiling.profile_update("pendulum-embed", repeats=1)
    n300 = sum(n for (name, shapes), (n, _) in p.ops.items()
               if name in ("mm", "addmm") and (300, 300) in shapes or
               name == "mm" and shapes == ((300, 1088), (1088, 300)))
    assert n300 == 72
    text = p.table()
    for kind in ("wide matmul", "thin matmul", "large other", "small other", "outside"):
        assert kind in text


def test_profile_command(capsys):
    """``symoden-bench profile`` prints the table; a family the task cannot take is an error
    (exit 1), said in one line."""
    from symoden_bench import cli

    assert cli.main(["profile", "--task", "pendulum-qp", "--repeats", "1", "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert "symoden on pendulum-qp" in out and "wide matmul" in out
    assert cli.main(["profile", "--task", "pendulum-qp", "--model", "geometric"]) == 1
    assert "does not support" in capsys.readouterr().err


def test_bench_table_states_each_rows_speed_up_over_the_reference():
    """``symoden-bench bench`` prints, beside each training row, its speed-up over the
    reference method measured in the same run (and none for the reference itself); for
    time-to-target rows, over the training seconds (evaluation left out)."""
    from symoden_bench.bench import table as _bench_table

    def row(name, group, mean, **info):
        return {"name": name, "group": group, "stats": {"mean": mean}, "extra_info": info}
    results = {"benchmarks": [
        row("test_training_update[cartpole-fast]", "update", 0.25),
        row("test_training_update[cartpole-reference]", "update", 1.0),
        row("test_time_to_paper_test_error[fast-tuned]", "target", 30.0, train_s=10.0),
        row("test_time_to_paper_test_error[reference]", "target", 100.0, train_s=90.0)]}
    lines = _bench_table(results).splitlines()
    fast = next(ln for ln in lines if "cartpole-fast]" in ln)
    assert "4.00x faster than the reference" in fast
    assert "faster" not in next(ln for ln in lines if "cartpole-reference]" in ln)
    assert "9.00x faster than the reference" in next(ln for ln in lines if "fast-tuned" in ln)
