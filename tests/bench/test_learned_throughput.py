"""bench.learned_throughput: the analytic FLOP count against torch's counter, a tiny run, the CLI."""

import pytest

torch = pytest.importorskip("torch")

from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from bench import cli  # noqa: E402
from bench.learned_throughput import (  # noqa: E402
    OFFICIAL_ROWS,
    _head_inputs,
    format_learned_report,
    head_flops,
    run_learned_throughput,
)
from learned import PoseHead  # noqa: E402


def _counted(head, counts):
    """FlopCounterMode's FLOPs per PoseHead submodule and in total for one eval forward on ``counts``."""
    q, t, p1, p2, _ = _head_inputs(len(counts), max(max(counts), 1), 0, seed=4)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        head(as_t(q), as_t(t), as_t(p1), as_t(p2), torch.tensor(counts))
    flops = {name: sum(ops.values()) for name, ops in counter.get_flop_counts().items()}
    return {name: flops.get(f"PoseHead.{name}", 0) for name, _ in head.named_children()}, counter.get_total_flops()


@pytest.fixture(scope="module")
def paper_head():
    torch.manual_seed(0)
    return PoseHead().eval()


@pytest.mark.parametrize("counts", [[5, 2, 0, 1], [3], [OFFICIAL_ROWS]])
def test_head_flops_match_torch_counter_per_submodule(counts):
    torch.manual_seed(1)
    head = PoseHead(pose_dim=32, geo_dim=64, decoder_dim=48, score_hidden=16, score_dim=8).eval()
    per_module, _ = _counted(head, counts)
    ours = head_flops(head, counts)
    assert {k: v for k, v in ours.items() if k != "total"} == per_module
    assert ours["total"] == sum(per_module.values())


def test_paper_head_flops_match_torch_counter_and_dominate(paper_head):
    counts = [8, 3]
    per_module, total = _counted(paper_head, counts)
    ours = head_flops(paper_head, counts)
    assert {k: v for k, v in ours.items() if k != "total"} == per_module
    # what the counter sees outside the Linear layers (the geometry's 3x3 products) is negligible
    assert 0 <= total - ours["total"] < 1e-4 * total
    # G by hand: 8 -> 1024, five 1024 -> 1024 layers in g_in, three in g_out, per correspondence
    assert ours["g_in"] + ours["g_out"] == 11 * 2 * (8 * 1024 + 8 * 1024 * 1024)


def test_head_flops_rejects_bad_input(paper_head):
    with pytest.raises(ValueError, match="counts"):
        head_flops(paper_head, [3, -1])
    with pytest.raises(ValueError, match="counts"):
        head_flops(paper_head, [])
    head = PoseHead(pose_dim=8, geo_dim=8, decoder_dim=8, score_hidden=8, score_dim=8)
    head.extra = torch.nn.Linear(2, 2)
    with pytest.raises(ValueError, match="head: submodule 'extra'"):
        head_flops(head, [2])


def test_tiny_run_reports_consistent_numbers(paper_head):
    threads = torch.get_num_threads()
    r = run_learned_throughput(pairs=4, matches=3, spread=1, loop_pairs=2, repeats=1, seed=3)
    assert torch.get_num_threads() == threads
    assert r.pairs == 4 and r.loop_pairs == 2 and r.threads == 1 and len(r.counts) == 4
    assert all(2 <= c <= 4 for c in r.counts)
    assert r.batched_flops == head_flops(paper_head, list(r.counts))["total"]
    assert r.padded_loop_flops == 2 * head_flops(paper_head, [OFFICIAL_ROWS])["total"]
    assert r.valid_loop_flops == head_flops(paper_head, list(r.counts[:2]))["total"]
    assert r.matmul_rows == sum(r.counts) and r.matmul_flops == 2 * sum(r.counts) * 1024 ** 2
    assert min(r.batched_s, r.padded_loop_s, r.valid_loop_s, r.matmul_s) > 0
    assert r.matmul_share == pytest.approx(r.batched_gflops / r.matmul_gflops)
    assert run_learned_throughput(pairs=4, matches=3, spread=1, loop_pairs=2, repeats=1, seed=3).counts == r.counts
    text = format_learned_report(r)
    assert "per-pair loop, padded to 50 rows" in text and "target >= 50%" in text


@pytest.mark.parametrize("kwargs, name", [({"pairs": 0}, "pairs"), ({"matches": 2, "spread": 2}, "spread"),
                                          ({"matches": 49, "spread": 2}, "spread"), ({"loop_pairs": 9, "pairs": 4}, "loop_pairs"),
                                          ({"threads": 0}, "threads"), ({"repeats": True}, "repeats")])
def test_run_rejects_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        run_learned_throughput(**kwargs)


def test_cli_learnbench(capsys):
    argv = ["learnbench", "--pairs", "3", "--matches", "2", "--spread", "0", "--loop-pairs", "1", "--repeats", "1"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "batched head" in out and "GFLOP/s" in out and "torch.mm (6 x 1024)" in out
    assert cli.main(["learnbench", "--matches", "1", "--spread", "1"]) == 2
    assert "spread" in capsys.readouterr().err
