#!/usr/bin/env bash
# The GPU machine's measurements. Stages run in the order given, several per device call where
# they fit its 10-minute limit; figures go to $OUT/<stage>.json, logs to $OUT/<stage>.log.
#
#   bash tools/gpu_session.sh plugin steps300  # co-rotational cost ratio (C and Warp); world-steps/s at
#                                              # 1..8192 worlds, 300-node box, C one/all cores
#   bash tools/gpu_session.sh steps2000      # the same for the 2,000-node box, and 50 x 16 worlds' memory
#   bash tools/gpu_session.sh parity         # 50 prism grasps, pickup, Warp (tolerances $PARITY_TOLERANCES,
#                                            # default "1e-4 scene") vs MuJoCo C (C's table from .parity/prism50
#                                            # when it came along, see below and tools/parity_warp.py; else C
#                                            # runs here first, into that folder, and its table comes back too)
#   BATTERY_GRASPS=50 BATTERY_TOLERANCE=1e-4 bash tools/gpu_session.sh battery  # four-test battery, box300
#                                            # (BATTERY_LIMIT=S cuts it sooner: the batches that ended are printed;
#                                            # STEPS2000_NWORLD="1 64" trims steps2000 the same way)
#   bash tools/gpu_session.sh caps           # world-steps/s of the 300-node box at 2,048 worlds ($CAPS_NWORLD),
#                                            # tolerance 1e-4, solver iteration caps $CAPS_ITERATIONS
#                                            # (default "scene 200 100 50"; scene = 1,000; CAPS_LIMIT=S, default 300)
#   bash tools/gpu_session.sh paritycap      # parity as above at tolerance 1e-4 and iteration caps $PARITY_CAPS ("100 200")
#   (BATTERY_ITERATIONS=100 runs the battery at that cap, BATTERY_SOLVER=newton with that solver,
#    BATTERY_TIMESTEPS="scene 0.002" at each step in turn, BATTERY_YOUNG="2e4 2e5 2e6 2e9" at each modulus in
#    turn (and the study from their own times); PARITY_TIMESTEPS the same for paritycap's Warp runs)
#   bash tools/gpu_session.sh newton         # world-steps/s of the 300-node box, CG against Newton, tolerance 1e-4,
#                                            # at $NEWTON_NWORLD worlds (default "64 512 2048")
#   bash tools/gpu_session.sh paritynewton   # parity as above at tolerance 1e-4 with the Newton solver
#   bash tools/gpu_session.sh ccd            # the box-vs-tetrahedron contact behind the CPU-device divergence, on CUDA
#                                            # (CCD_LIMIT=S, default 300)
#   bash tools/gpu_session.sh checks         # the direction batch's per-step checks against mjw.step, 800 worlds,
#                                            # 300- and 2,000-node boxes (tools/bench_direction_checks.py)
#   bash tools/gpu_session.sh concurrent     # the battery (tolerance 1e-4, cap $BATTERY_ITERATIONS, default 100), then
#                                            # $CONCURRENT (default 4) batteries at once, one CUDA stream each
#                                            # (CONCURRENT_BASELINE=0 skips the single battery: run `battery` with
#                                            # BATTERY_ITERATIONS=100 on the same warm machine first;
#                                            # BATTERY_TESTS=pickup runs only that test, in both stages;
#                                            # CONCURRENT_ARGS="--concurrent-unconditional --concurrent-chunk-steps 10"
#                                            # runs the concurrent ones with fixed solve loops and short chunks)
#   bash tools/gpu_session.sh streams        # do batches on separate streams step at once? graphs of 3 x 50 worlds in
#                                            # turn, at once, in the host loop's pattern, and as one 150-world batch,
#                                            # solve loops conditional and fixed (tools/bench_streams.py; STREAMS_ARGS
#                                            # adds its options, e.g. "--moduli 2e4 2e5 2e6")
#   bash tools/gpu_session.sh launches       # kernel launches per step of a 50-world batch on CUDA, eager, with the
#                                            # loops' real iteration counts (tools/count_launches.py)
#   bash tools/gpu_session.sh loops          # the pickup host loops of 3 x 50 worlds for $LOOPS_CHUNKS (10) chunks of 50
#                                            # steps, in turn against interleaved by warp.run_concurrently (bench_streams --loops)
#   bash tools/gpu_session.sh copies         # K copies of the box scene in one model (a unit each), 50 worlds: step cost
#                                            # against the units in turn and one model of K x 50 worlds, K = 1 2 4 8
#                                            # (tools/bench_copies.py; COPIES_ARGS adds its options)
#   bash tools/gpu_session.sh copiesmoduli   # the same with three copies at 2e4, 2e5 and 2e6 Pa
#   bash tools/gpu_session.sh profile        # a step's GPU time by kernel at 50 and 336 worlds (2 ms, cap 50),
#                                            # and the step with MuJoCo Warp's block_dim sets $PROFILE_SETS against its
#                                            # defaults (tools/profile_step.py; PROFILE_ARGS adds its options, e.g.
#                                            # "--efm": also each of backends.warp_efm's forms against MuJoCo Warp's own)
#   bash tools/gpu_session.sh efm            # warp_efm's K product against MuJoCo Warp's at 150 and 1,040 worlds: time per
#                                            # product of each tile layout, largest difference (tools/bench_efm.py)
#   bash tools/gpu_session.sh capture        # a 50-grasp pickup batch (0.5 s hold, 2 ms, cap 50) with every step uncaptured
#                                            # against the backend's graphs (tools/bench_capture.py; CAPTURE_ARGS adds options)
#   bash tools/gpu_session.sh shared         # the 2e5 Pa battery alone, then 2e4, 2e5 and 2e6 Pa as $SHARED_CONCURRENT (3;
#                                            # empty: none) batteries side by side, then as one battery whose batches hold all three
#                                            # moduli's grasps (backends.warp_moduli); step $BATTERY_TIMESTEPS (0.002), tolerance
#                                            # 1e-4, cap $BATTERY_ITERATIONS (50); SHARED_ARGS adds options (e.g.
#                                            # --no-single-battery, or "--shared-objects 1 2": also two such batteries at once,
#                                            # or --mujoco-warp-solve: without backends.warp_efm, the baseline)
#   bash tools/gpu_session.sh cmoduli        # MuJoCo C's pickup table of the prism's 50 grasps at 2e4, 2e5 and 2e6 Pa on
#                                            # $C_JOBS (12) CPU cores, into .parity/prism50_soft (resumes; run it in the
#                                            # background beside a GPU stage: `bash tools/gpu_session.sh cmoduli &`)
#   bash tools/gpu_session.sh paritymoduli   # the prism's pickup parity at those moduli against that table: Warp with the
#                                            # three moduli in one shared batch, then one battery each (step $PARITY_TIMESTEPS,
#                                            # 0.002; 1e-4; cap $PARITY_CAPS, 50; the soft moduli's default is 0.001 and 50;
#                                            # PARITYMODULI_FORMS=shared: the shared batch only)
#   bash tools/gpu_session.sh aot            # unpack .warpaot/kernels-sm90.tar.xz into Warp's kernel cache
#   bash tools/gpu_session.sh warm           # compile every kernel there instead (no .warpaot)
#
# Carrying (64 MiB a call): call 1 carries .dev1, .warpaot and .whl and runs
#   bash .dev1/receive.sh 1 && python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl \
#     && bash tools/gpu_session.sh aot
# (/tmp and the kernel cache outlive the call; the repository's ignored folders do not: a carried
# folder is there only in the call that names it). Call 2 carries .dev2, the plugin's .so and, for
# parity, .parity/prism50/grasps.npy and .parity/prism50/c/results.parquet, and runs
#   bash .dev2/receive.sh 2 && export PYTHONPATH=/tmp/site:$PWD && bash tools/gpu_session.sh <stages>
#
# Kernels: the first CUDA run compiles MuJoCo Warp's kernels, ~6 min on this machine. The archive
# made on any machine by `python tools/warp_aot.py` (NVRTC needs no GPU) replaces that; each stage
# prints how many modules were loaded from the cache and how many still had to be compiled.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-session}
mkdir -p "$OUT"
export PYTHONPATH=${PYTHONPATH:-}:$PWD PYTHONUNBUFFERED=1 MUJOCO_GL=${MUJOCO_GL:-egl}
[ $# -gt 0 ] || { echo "usage: gpu_session.sh aot|warm|shared|efm|cmoduli|paritymoduli|plugin|steps300|steps2000|caps|newton|parity|paritycap|paritynewton|battery|ccd|checks|streams|loops|launches|copies|copiesmoduli|concurrent|profile|capture ..." >&2; exit 2; }

# Warp prints one line per module load; they go to a side file and are summed up per stage. A stage
# cut by its limit gets SIGABRT, on which Python's faulthandler prints where every thread was (exit 134).
run() {
  local stage=$1 limit=$2; shift 2
  local started=$SECONDS
  timeout -s ABRT "$limit" python3 -X faulthandler "$@" 2>&1 | tee "$OUT/$stage.full.log" \
    | grep --line-buffered -v "^Module .* load on device" | tee "$OUT/$stage.log"
  local rc=${PIPESTATUS[0]}
  grep "^Module .* load on device" "$OUT/$stage.full.log" > "$OUT/$stage.modules.log"
  rm -f "$OUT/$stage.full.log"
  awk -v stage="$stage" '/\(compiled\)/ {n++; ms += $(NF-2)} /\(cached\)/ {c++}
    END {printf "[%s] kernel modules: %d from the cache, %d compiled (%.0f s)\n", stage, c, n, ms / 1000}' "$OUT/$stage.modules.log"
  echo "[$stage] exit $rc after $((SECONDS - started)) s"
}

return_tables() {  # per grasp, for analysis on the other machine (C's too, where it ran here)
  for table in .parity/prism50/w_*/results.parquet .parity/prism50/c/results.parquet; do
    [ -f "$table" ] && cp "$table" "$OUT/parity_$(basename "$(dirname "$table")").parquet"
  done
  [ -f .parity/prism50/grasps.npy ] && cp .parity/prism50/grasps.npy "$OUT/parity_grasps.npy"
}

# C's table alone (grasps.npy + c/results.parquet) is small enough to carry beside .dev2; without
# it C runs here first, into the same folder
c_dir=(--c-dir .parity/prism50); [ -f .parity/prism50/c/results.parquet ] && c_dir+=(--c-table)

for stage in "$@"; do
  case "$stage" in
    aot)  # Warp's own cache location rule (WARP_CACHE_PATH, else the user cache folder)
      cache=${WARP_CACHE_PATH:-$HOME/.cache/warp}
      mkdir -p "$cache" && tar -xJf .warpaot/kernels-sm90.tar.xz -C "$cache" || exit 1
      echo "kernel cache: $(ls "$cache"/*/ | wc -l) modules in $cache" ;;
    warm) run warm 590 tools/bench_warp.py --nworld 2 --grasps 0 --c-seconds 1 --json "$OUT/warm.json" ;;
    plugin) run plugin 300 tools/bench_plugin.py --nworld 1024 --json "$OUT/plugin.json" ;;
    # world-steps/s: 20 timed steps in one CUDA graph after 10 eager ones, per nworld (a 2,000-node
    # box at 8,192 worlds is ~150 s of stepping); the looser Warp tolerance on the 300-node box
    steps300) run steps300 540 tools/bench_warp.py --objects box300 --nworld 1 64 512 2048 8192 --tolerance scene 1e-4 \
                --steps 20 --warmup 10 --grasps 0 --json "$OUT/steps300.json" ;;
    # A batch's solve iterates until its slowest world stops: the cost of the cap's tail
    caps) run caps "${CAPS_LIMIT:-300}" tools/bench_warp.py --objects box300 --nworld ${CAPS_NWORLD:-2048} --tolerance 1e-4 --iterations ${CAPS_ITERATIONS:-scene 200 100 50} \
            --steps 20 --warmup 10 --grasps 0 --c-seconds 2 --json "$OUT/caps.json" ;;
    steps2000) run steps2000 540 tools/bench_warp.py --objects box2000 --nworld ${STEPS2000_NWORLD:-1 64 512 2048 8192} \
                 --steps 20 --warmup 10 --grasps 0 --json "$OUT/steps2000.json" ;;
    parity)
      run parity 570 tools/parity_warp.py --grasps 50 --tests pickup "${c_dir[@]}" --warp-tolerance ${PARITY_TOLERANCES:-1e-4 scene} \
        --json "$OUT/parity.json"
      return_tables ;;
    paritycap)
      run paritycap 570 tools/parity_warp.py --grasps 50 --tests pickup "${c_dir[@]}" --warp-tolerance 1e-4 \
        --warp-iterations ${PARITY_CAPS:-100 200} --warp-timestep ${PARITY_TIMESTEPS:-scene} --json "$OUT/paritycap.json"
      return_tables ;;
    newton) run newton "${NEWTON_LIMIT:-420}" tools/bench_warp.py --objects box300 --nworld ${NEWTON_NWORLD:-64 512 2048} --tolerance 1e-4 \
              --solver cg newton --steps 20 --warmup 10 --grasps 0 --c-seconds 1 --json "$OUT/newton.json" ;;
    paritynewton)
      run paritynewton 570 tools/parity_warp.py --grasps 50 --tests pickup "${c_dir[@]}" --warp-tolerance 1e-4 \
        --warp-solver newton --json "$OUT/paritynewton.json"
      return_tables ;;
    # killed short of the 10-minute call limit so the log still comes back
    battery) run battery "${BATTERY_LIMIT:-570}" tools/bench_warp.py --objects box300 --nworld 64 --steps 10 --warmup 10 --grasps "${BATTERY_GRASPS:-50}" \
               --tolerance ${BATTERY_TOLERANCE:-1e-4} --iterations ${BATTERY_ITERATIONS:-scene} --solver ${BATTERY_SOLVER:-scene} --c-seconds 1 \
               --timestep ${BATTERY_TIMESTEPS:-scene} --young ${BATTERY_YOUNG:-2e5} \
               --battery-tests ${BATTERY_TESTS:-pickup reorient linear angular} --json "$OUT/battery.json" ;;
    ccd) run ccd "${CCD_LIMIT:-300}" tools/warp_ccd_repro.py --device cuda ;;
    streams) run streams 300 tools/bench_streams.py --unconditional ${STREAMS_ARGS:-} --json "$OUT/streams.json" ;;
    loops) run loops 300 tools/bench_streams.py --steps 10 --rounds 1 --repeats 2 --loops ${LOOPS_CHUNKS:-10} --json "$OUT/loops.json" ;;
    copies) run copies 300 tools/bench_copies.py --copies 1 2 4 8 ${COPIES_ARGS:-} --json "$OUT/copies.json" ;;
    copiesmoduli) run copiesmoduli 300 tools/bench_copies.py --moduli 2e4 2e5 2e6 --copies 1 3 ${COPIES_ARGS:-} --json "$OUT/copiesmoduli.json" ;;
    launches) run launches 300 tools/count_launches.py --device cuda --nworld 50 --json "$OUT/launches.json" ;;
    # not linesearch_iterative=512: an H100 refuses its launch (CUDA error 701, too many resources)
    profile) run profile "${PROFILE_LIMIT:-540}" tools/profile_step.py --block-dim ${PROFILE_SETS:-eff_pcg=256 eff_pcg=512 solve_LD_sparse_fused=256 \
               update_gradient_grad=512,solve_beta_accumulate=512,solve_search_update_cg=512,solve_init_search_cg=512} \
               ${PROFILE_ARGS:-} --json "$OUT/profile.json" ;;
    capture) run capture 300 tools/bench_capture.py --device cuda --grasps 50 --hold-time 0.5 ${CAPTURE_ARGS:-} --json "$OUT/capture.json" ;;
    checks) run checks 300 tools/bench_direction_checks.py --json "$OUT/checks.json" ;;
    efm) run efm "${EFM_LIMIT:-150}" tools/bench_efm.py ${EFM_ARGS:-} --json "$OUT/efm.json" ;;
    # the single battery (the baseline, same run), then $CONCURRENT batteries at once on their own streams
    concurrent) run concurrent "${CONCURRENT_LIMIT:-570}" tools/bench_warp.py --objects box300 --nworld 64 --steps 10 --warmup 10 \
                  --grasps "${BATTERY_GRASPS:-50}" --tolerance 1e-4 --iterations ${BATTERY_ITERATIONS:-100} --concurrent ${CONCURRENT:-4} \
                  --c-seconds 1 --battery-tests ${BATTERY_TESTS:-pickup reorient linear angular} \
                  $([ "${CONCURRENT_BASELINE:-1}" = 0 ] && echo --no-single-battery) ${CONCURRENT_ARGS:-} --json "$OUT/concurrent.json" ;;
    shared) run shared "${SHARED_LIMIT:-570}" tools/bench_warp.py --objects box300 --nworld 64 --steps 10 --warmup 10 \
              --grasps "${BATTERY_GRASPS:-50}" --tolerance 1e-4 --iterations ${BATTERY_ITERATIONS:-50} --timestep ${BATTERY_TIMESTEPS:-0.002} \
              $([ -n "${SHARED_CONCURRENT-3}" ] && echo --concurrent ${SHARED_CONCURRENT-3}) --shared ${SHARED:-3} --c-seconds 1 \
              --battery-tests ${BATTERY_TESTS:-pickup reorient linear angular} ${SHARED_ARGS:-} --json "$OUT/shared.json" ;;
    cmoduli)
      run cmoduli "${C_LIMIT:-570}" tools/parity_warp.py --young 2e4 2e5 2e6 --grasps 50 --tests pickup --c-dir .parity/prism50_soft \
        --c-only --jobs "${C_JOBS:-12}"
      [ -f .parity/prism50_soft/c/results.parquet ] && cp .parity/prism50_soft/c/results.parquet "$OUT/cmoduli.parquet" ;;
    paritymoduli)
      # PARITYMODULI_FORMS=shared runs only the shared batch (the backend's form for a study)
      forms=("" --warp-separate-moduli); [ "${PARITYMODULI_FORMS:-both}" = shared ] && forms=("")
      for form in "${forms[@]}"; do
        run "paritymoduli${form:+_separate}" "${PARITY_LIMIT:-280}" tools/parity_warp.py --young 2e4 2e5 2e6 --grasps 50 --tests pickup \
          --c-dir .parity/prism50_soft --c-table --warp-tolerance 1e-4 --warp-iterations ${PARITY_CAPS:-50} \
          --warp-timestep ${PARITY_TIMESTEPS:-0.002} $form --json "$OUT/paritymoduli${form:+_separate}.json"
      done
      for table in .parity/prism50_soft/w_*/results.parquet; do
        [ -f "$table" ] && cp "$table" "$OUT/paritymoduli_$(basename "$(dirname "$table")").parquet"
      done ;;
    *) echo "gpu_session.sh: unknown stage $stage" >&2; exit 2 ;;
  esac
done
