"""bench.frame runs the path tracer at several b (one compile: b is traced) and writes its table."""
from bench import frame


def test_bench_frame_pt_rows(tmp_path):
    out = tmp_path / "frame.md"
    assert frame.main(["--variant", "pt", "--bounces", "0,2", "--scenes", "cornell_1al", "--res", "8x8",
                       "--frames", "2", "--warmup", "0", "--out", str(out)]) == 0
    rows = [ln for ln in out.read_text().splitlines() if ln.startswith("| Cornell")]
    assert len(rows) == 2
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    assert [c[2] for c in cells] == ["0", "2"]  # b
    assert len(cells[0][13].split(" / ")) == 1 and len(cells[1][13].split(" / ")) == 3  # rays/px at x_1 … x_{b+1}
    assert float(cells[1][7]) < float(cells[0][7])  # b = 2 reuses b = 0's compile: its first call is one frame
