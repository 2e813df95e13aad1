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
    """bench.restir's pt table: a row per (variant, b), the stages gbuffer / x_1 DI / pt / viscache, one compile for
    every b (pt+cache, and pt+pool whose pool fill is x_1's DI stage; plain pt is the row without either)."""
    from bench import restir

    out = tmp_path / "restir.md"
    assert restir.main(["--variants", "pt+cache,pt+pool", "--bounces", "0,2", "--scenes", "cornell_1al", "--res", "8x8",
                        "--frames", "2", "--warmup", "1", "--repeats", "1", "--out", str(out)]) == 0
    text = out.read_text().splitlines()
    assert text[0].startswith("device: ") and text[2].startswith("| scene | variant | b | frame ms | ms/bounce |")
    assert not any("| initial |" in ln for ln in text)  # pt only: no ReSTIR table
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in text if r.startswith("| Cornell")]
    assert [(c[1], c[2]) for c in cells] == [("pt+cache", "0"), ("pt+cache", "2"), ("pt+pool", "0"), ("pt+pool", "2")]
    for c in cells:
        b = int(c[2])
        assert abs(float(c[4]) - float(c[3]) / (b + 1)) < 0.01 + 1e-3 * float(c[3])  # ms/bounce = ms/(b+1)
        assert float(c[5]) > 0 and float(c[7]) > 0  # gbuffer, pt stages
        if c[1] == "pt+cache":
            assert c[6] == "—" and float(c[8]) > 0 and float(c[14]) > 0  # no x_1 DI stage; viscache stage, vc MB
        else:
            assert float(c[6]) > 0 and c[8] == "—"  # the pool fill; no cache
        assert len(c[11].split(" / ")) == b + 1  # rays/px at x_1 … x_{b+1}
    assert float(cells[1][9]) < float(cells[0][9]) and float(cells[3][9]) < float(cells[2][9])  # b = 2 reuses b = 0's compile


def test_bench_profile_lists_the_frames_ops(tmp_path):
    """bench.profile traces frames and tabulates the ops by time: on the CPU the XLA ops of the host threads (no
    dispatch wrappers), shares summing to at most 100 %."""
    from bench import profile

    out = tmp_path / "profile.md"
    assert profile.main(["--scene", "cornell_1al", "--variants", "vanilla", "--res", "8x8", "--frames", "2",
                         "--warmup", "0", "--top", "5", "--out", str(out)]) == 0
    text = out.read_text()
    assert "### vanilla" in text and "| kernel | ms/frame | % of traced | launches/frame |" in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| `")]
    assert 0 < len(rows) <= 5 and not any("PjitFunction" in r or "Execute" in r for r in rows)
    share = [float(r.strip("|").split("|")[2]) for r in rows]
    assert share == sorted(share, reverse=True) and sum(share) <= 100.0 + 1e-6
