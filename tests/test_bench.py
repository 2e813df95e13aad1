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


def test_bench_restir_pt_rows(tmp_path):
    """bench.restir's pt table: a row per (variant, b), the stages gbuffer / pt / viscache, one compile for every b
    (pt+cache only, to keep it fast: plain pt is the same row without the viscache stage)."""
    from bench import restir

    out = tmp_path / "restir.md"
    assert restir.main(["--variants", "pt+cache", "--bounces", "0,2", "--scenes", "cornell_1al", "--res", "8x8",
                        "--frames", "2", "--warmup", "1", "--repeats", "1", "--out", str(out)]) == 0
    text = out.read_text().splitlines()
    assert text[0].startswith("device: ") and text[2].startswith("| scene | variant | b | frame ms | ms/bounce |")
    assert not any("| initial |" in ln for ln in text)  # pt only: no ReSTIR table
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in text if r.startswith("| Cornell")]
    assert [(c[1], c[2]) for c in cells] == [("pt+cache", "0"), ("pt+cache", "2")]
    for c in cells:
        b = int(c[2])
        assert abs(float(c[4]) - float(c[3]) / (b + 1)) < 0.01 + 1e-3 * float(c[3])  # ms/bounce = ms/(b+1)
        assert float(c[5]) > 0 and float(c[6]) > 0 and float(c[7]) > 0  # gbuffer, pt, viscache stages
        assert len(c[10].split(" / ")) == b + 1  # rays/px at x_1 … x_{b+1}
        assert float(c[13]) > 0  # vc MB
    assert float(cells[1][8]) < float(cells[0][8])  # b = 2 reuses b = 0's compile
