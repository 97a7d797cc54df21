"""Where one scheme's analysis spends its time: cProfile of ``analyse_scheme`` on a scheme
of the bundled sample data (read from a fresh SQLite file; the load is not profiled).

    python benchmarks/profile_scheme.py [LABEL]     # default D55-W40

docs/performance.md ("One scheme's analysis, profiled") has the figures.
"""
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

from pipeline.analysis.scheme import analyse_scheme
from pipeline.store.analysis import load_scheme, scheme_ids
from pipeline.store.db import make_engine, reading_session, upgrade_to_head
from pipeline.store.ingest import ingest_paths

LABEL = sys.argv[1] if len(sys.argv) > 1 else "D55-W40"
DB = Path(tempfile.mkdtemp()) / "profile.db"
eng = make_engine(f"sqlite:///{DB}")
upgrade_to_head(eng)
ingest_paths(eng, [Path("sample_data")], echo=lambda *a, **k: None)
with reading_session(eng) as s:
    data = next(d for d in (load_scheme(s, i) for i in scheme_ids(s)) if d.label == LABEL)
t0, c0 = time.perf_counter(), time.process_time()
pr = cProfile.Profile()
pr.enable()
res = analyse_scheme(data, "dm")
pr.disable()
print(f"wall {time.perf_counter()-t0:.2f} s, CPU {time.process_time()-c0:.2f} s; fit {res.fit_seconds:.2f} s, contour {res.contour_seconds:.2f} s, validation {res.validation_seconds:.2f} s")
st = pstats.Stats(pr)
st.sort_stats("cumulative").print_stats(45)
st.sort_stats("tottime").print_stats(20)
