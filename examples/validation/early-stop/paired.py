#!/usr/bin/env python3
"""What the service's derived early stop changes, paired on the same packings.

Runs the two sweeps of this folder (B = 20 d, H/B = 1, E = 1e4, tau = 1, v_inf 0.5-5,
5 seeds): `derived.json` requires f0 and t_peak, so the service stops each test 1 d after
the peak, guarded by stop_after_peak_not_before; `to-8d.json` also requires f_post, so
every test runs to 8 d. Both use the same seeds, hence the same packings. Prints the paired
differences of F0, t_peak and alpha (the group fit's formula, per seed) and the cost.

    cargo build --release -p server
    python3 examples/validation/early-stop/paired.py [DB]   (default /tmp/early-stop.sqlite)
"""
import json, math, os, subprocess, sys, time, urllib.request

here = os.path.dirname(os.path.abspath(__file__))
root = os.path.abspath(os.path.join(here, "..", "..", ".."))
db = sys.argv[1] if len(sys.argv) > 1 else "/tmp/early-stop.sqlite"
port = 18560
server = subprocess.Popen(
    [os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(root, "target")), "release", "server"),
     "--db", db, "--listen", f"127.0.0.1:{port}", "--local-workers", "2",
     "--submit", os.path.join(here, "derived.json"), "--submit", os.path.join(here, "to-8d.json")],
    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
try:
    while True:
        time.sleep(5)
        try:
            sweeps = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/api/sweeps"))
        except OSError:
            continue
        if len(sweeps) >= 2 and all(s["progress"]["state"] != "active" for s in sweeps):
            break
    rows = json.load(urllib.request.urlopen(urllib.request.Request(
        f"http://127.0.0.1:{port}/api/sql", headers={"content-type": "application/json"},
        data=json.dumps({"sql": "SELECT s.name, r.seed, r.v_inf, r.f0, r.f_s, r.t_peak, r.grain_steps "
                                "FROM runs r JOIN sweeps s ON s.id = r.sweep_id"}).encode())))["rows"]
finally:
    server.terminate()
A = {(r[1], r[2]): r for r in rows if r[0].startswith("early stop: derived")}
B = {(r[1], r[2]): r for r in rows if r[0].startswith("early stop: none")}
keys = sorted(set(A) & set(B))
def mean_se(xs):
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    return m, sd / math.sqrt(len(xs))
d = [A[k][3] / B[k][3] - 1 for k in keys]
m, se = mean_se(d)
print(f"F0: {len(keys)} pairs, mean relative difference {100*m:+.3f} % ± {100*se:.3f} %, "
      f"largest {100*max(d, key=abs):+.2f} %, identical in {sum(A[k][3] == B[k][3] for k in keys)}")
print(f"t_peak identical in {sum(A[k][5] == B[k][5] for k in keys)} of {len(keys)}")
def alpha(rs):
    return sum(r[2] * (r[3] - r[4]) for r in rs) / sum(r[2] ** 2 for r in rs)
seeds = sorted({k[0] for k in keys})
da = [alpha([A[k] for k in keys if k[0] == s]) / alpha([B[k] for k in keys if k[0] == s]) - 1 for s in seeds]
m, se = mean_se(da)
print(f"alpha per seed: {100*m:+.3f} % ± {100*se:.3f} % over {len(seeds)} seeds")
ca, cb = sum(A[k][6] for k in keys), sum(B[k][6] for k in keys)
print(f"grain-steps: {ca:.3e} with the early stop, {cb:.3e} to 8 d ({100*(ca/cb-1):+.0f} %)")
