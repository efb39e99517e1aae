#!/usr/bin/env bash
# The moving-reference experiment (issue 20, docs/tracking.md): the sample recordings' seeds and
# configurations made with --tracker ndi (a moving patient), then lmaps pipeline with the tool in
# the reference's frame and in the tracker's frame; prints PTM, TFM and the tip error of each.
#   bash benchmarks/moving_reference.sh [WORK_DIR]      (about 30 s)
set -euo pipefail
S=$(cd "$(dirname "$0")/.." && pwd)/sample_data
W=${1:-$(mktemp -d)}; mkdir -p "$W"; W=$(cd "$W" && pwd)
rm -rf $W/study $W/out-*
mkdir -p $W/study
cd $W/study
lmaps synth pivot --seed 3 --tracker ndi -o pivot --json > pivot.json
lmaps synth milling --path raster --seed 1 --config $S/configs/milling-raster.toml --tracker ndi -o milling-raster --json > raster.json
lmaps synth milling --path brownian --seed 5 --config $S/configs/milling-brownian.toml --tracker ndi -o milling-brownian --json > brownian.json
lmaps synth compliance --seed 4 -o compliance > /dev/null
python - <<'PY'
import json
for frame in ("reference", "tracker"):
    lines = ['[pipeline]', 'blueprint = [0.0, 0.0, 180.0]', '']
    for name, js in (("pivot", "pivot.json"), ("milling-raster", "raster.json"), ("milling-brownian", "brownian.json")):
        t = json.load(open(js))["tracker"]
        inputs = [f"{name}/recording.mcap", f"{name}/tracker.csv"] + (["%s/audio.flac" % name] if name != "pivot" else [])
        lines += ["[[recording]]", f'name = "{name}"', f'role = "{"pivot" if name == "pivot" else "milling"}"',
                  "inputs = [" + ", ".join(f'"{x}"' for x in inputs) + "]", f'truth = "{name}/truth.h5"',
                  "[recording.ingest]", f"rate = {t['rate_hz']}", f"start_ns = {t['start_ns']}"]
        lines.append('tf = ["2", "1"]' if frame == "reference" else 'tool = "1"')
        if name != "pivot":
            lines.append('audio = "audio.flac"')
        lines.append("")
    lines += ["[[recording]]", 'name = "compliance"', 'role = "compliance"', 'inputs = ["compliance/recording.mcap"]',
              'truth = "compliance/truth.h5"', ""]
    open(f"{frame}.toml", "w").write("\n".join(lines))
PY
lmaps pipeline $W/study --manifest $W/study/reference.toml -o $W/out-reference --quiet > /dev/null
lmaps pipeline $W/study --manifest $W/study/tracker.toml -o $W/out-tracker --quiet > /dev/null
W="$W" python - <<'PY'
import json, os
for frame in ("reference", "tracker"):
    s = json.load(open(os.path.join(os.environ["W"], f"out-{frame}", "summary.json")))
    for name in ("milling-raster", "milling-brownian"):
        m = s["sessions"][name]
        share = lambda v: 100 * m[v]["correct"] / (m[v]["correct"] + m[v]["incorrect"])
        print(f"{frame:9s} {name:17s} PTM {m['ptm']['correct']}/{m['ptm']['incorrect']} ({share('ptm'):.1f} %)  "
              f"TFM {m['tfm']['correct']}/{m['tfm']['incorrect']} ({share('tfm'):.1f} %)  tip error mean/max "
              f"{m['tip_error_mm']['mean']:.2f}/{m['tip_error_mm']['max']:.2f} mm")
    print(frame, "warnings:", [w for w in s.get("warnings", []) if "tracked" in w or "compliance" in w][:3])
PY
