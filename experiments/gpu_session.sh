#!/usr/bin/env bash
# Device calls; results under $OUT (at most 8 files come back: keep them few).
#   sim    the simulator: spatial jax step vs C (speed, 3D agreement with/without gravity),
#          planar step after the weld fix (stress paths, batch 10,000), MJX vs C f32/f64
#   early_stop  1000 random goals / 100 U-shapes (shipped model, tuned), the jax plant's
#          early stop at the first crossing, after 2 s held, and off
#   hold   issue 29, ~9 min: the main command with its default controller=hold and the
#          shipped bilstm_tracking (100 U-shapes, 1000 random goals), then hold's
#          candidates (experiments/hold_variants.json) with bilstm_tracking on the U
#   hold_sweep  issue 29, ~8 min: hold-mode candidates (experiments/hold_variants2.json)
#          with bilstm_tracking, 100 U-shapes and 200 random goals each
#   hold2  issue 29, ~9 min: the main command's 1000 random goals, then the simulator as
#          the model (100 U, 100 random goals) in what time is left
#   hold3  issue 29, ~9.5 min: the main command's 1000 random goals with
#          controller.hold_to_ref=true, then hold vs hold_to_ref with the oracle (100 random
#          goals) and bilstm_tracking (100 U) in the time left
#   hold4  issue 29, ~9.5 min: 100 U-shapes through the main command with
#          controller.hold_to_ref=true and without, the oracle with it on 100 random goals
#   hold5  the main command's 1000 random goals with controller.hold_to_ref=false (~4.5 min)
#   hold8  issue 29, ~10 min: the preset with its plan library (controller.hold_ramps):
#          the main command's 1000 random goals and 100 U-shapes, the oracle on 100 U
#   hold9  issue 29, ~10 min: the oracle on 100 random goals, then the main command's 1000
#          random goals with controller.hold_ramps=[] controller.hold_tol_weight=0 (the
#          preset before them, on the same machine)
#   hold_k rg|u  issue 29: the main command (1000 random goals, ~7 min at K 40, or 100
#          U-shapes) with controller.n_samples=$KS (default 40), its run directory kept
#   next   the next session's first call (~9 min): lab_3d_platform with hold_spatial and the
#          MLP on its own dataset (25 trials), 1000 random goals with the 128-unit
#          mlp_tracking on the GPU beside the biLSTM's figure, the controller step of the
#          tracking models on the GPU
#   hold6  hold (with hold_to_ref) vs hold-mode sigma x0.02 vs hold_exit 4 cm, bilstm, 100
#          random goals of 20 s each (~6.5 min)
#   hold7  the oracle, 100 U-shapes of 20 s with the preset (~3 min)
#   quick  the Pallas cell's MPPI step and the two training layers (bf16), ~3 min
#   perf   paper-config training throughput (batch-major vs node-major layer) and device
#          traces (profile_step.py), the biLSTM MPPI step's roofline (K 1024/4096, bf16/f32,
#          with the per-shape bound) and its trace, the fused Pallas cell's step
#   headline  the main command: +experiment=u_shape (trains = the retrained bilstm_tracking,
#          exported), then controller=tuned; headline2: random_goals, paper_sim and tuned
#   arm    the Panda in the loop: U-shape (100) and random goals (1000), ideal TCP vs the
#          one-way jax arm vs the arm with the fitted law (shipped bilstm_tracking)
#   arm_model  a model trained on data through the arm, U-shape through the arm and ideal
#   lab [scenario...]  the lab scenarios (default all three) with paper_exp (their datasets
#          and models first), LAB_TRIALS trials (25) with controller.seed=LAB_SEED (0)
#   lab25 SCENARIO  issues 29/33: a lab scenario's main command as a GPU runs it (its own
#          tracking dataset, the paper biLSTM fine-tuned 10 epochs on it: most of 6 min 40 s on an
#          H100), LAB_TRIALS trials (25) with its preset; a second call within 30 s reuses
#          the cached model (the trials: 1-2 min). LAB_EXTRA: more overrides
#   lab_mlp SCENARIO  the MLP a CPU runs for that scenario (20 epochs on its dataset), exported
#   generalist / generalist_eval  one model for every planar cable, unconditioned and
#          conditioned (model.condition), then both on the lab scenarios
#   randomized  domain randomization: jax generation throughput off / on, the full
#          dataset=randomized, a 500-trajectory spatial platform variant on C MuJoCo
#   retrain  the tracking dataset with the corrected step; bilstm_tracking and mlp_tracking
#          retrained as shipped (10 epochs from bilstm_paper; MLP 20 epochs), exported
#   diag   MJX vs C at full size over 5 s (16 trajectories) + the model benchmark (all kinds)
#   tracking  fine-tune the shipped paper biLSTM on the tracking dataset ($2 s of training), then
#          closed-loop U-shape / random goals side by side with the shipped paper-data model
#   bench / loop  the first / second half of short
#   short  the essentials in one call: training throughput (hand-written vs autodiff
#          backward), MPPI latency bf16 vs float32, jax backend vs C, U-shape success in
#          float32 vs bf16, 1000 random goals (tuned, bf16), paper_exp on the U-shape
#   speed  the fuller benchmarks: all biLSTM variants (and CUDA-graph command buffers),
#          the whole bf16 MPPI grid, the simulator with its agreement check
#   mlp [epochs]  biLSTM layouts' MPPI latency; train the MLP on the full tracking dataset,
#          export it, its MPPI latency
#   mlp_loop  closed loop (U-shape 100, random goals 1000) with the shipped MLP
#   train_speed  training-throughput variants (flat AdamW, node-major, bf16, CUDA graphs)
#   issue3 rollout_steps 1 5, then train_speed
#   bf16_train [epochs] [seed]  the paper config from scratch in bf16 and in float32, same seed
#   rollout_steps [epochs] [k]  fine-tune the shipped paper model on the full paper
#          dataset with rollout_steps=1 and =k side by side
#   main   model benchmark (biLSTM) -> epochs that fit; full paper dataset; paper-config
#          training (rollout_steps=$2); export of the shipped model; u_shape and
#          random_goals with the trained model; MPPI latency
set -u
part=${1:-main}
export PYTHONUNBUFFERED=1
log="$OUT/log.txt"
tune() {  # tune TIMEOUT_S TAIL_LINES ARGS...: experiments/tune_controller.py ARGS, its table logged
  local t=$1 n=$2; shift 2
  timeout "$t" python3 experiments/tune_controller.py "$@" 2>&1 | grep -v -i warp | tail -"$n" | tee -a "$log"
}
if [ "$part" = sim ]; then
  # the simulator issue, most important first: the spatial jax step's throughput beside
  # the threaded C rollout; the planar step at batch 10,000 beside C; MJX vs C over 5 s
  # (16 trajectories, float32); the spatial step's agreement on 3D paths with and without
  # gravity; MJX in float64. Later items are skipped once the call has run 300 s, so that
  # the headline call still fits the session's device time.
  timeout 130 python3 experiments/bench_sim.py --out "$OUT" --parts spatial 2>&1 \
      | grep '^{' | cut -c1-300 | tee -a $log
  timeout 60 python3 experiments/bench_sim.py --out "$OUT/planar" --parts jax,c --batches 10000 2>&1 \
      | grep '^{' | cut -c1-300 | tee -a $log
  [ $SECONDS -lt 300 ] && timeout 100 python3 experiments/diag_mjx.py --variant f32 --n 16 --duration 5.0 2>&1 \
      | grep '^{' | tee "$OUT/diag_mjx_f32.json" | cut -c1-2500 | tee -a $log
  [ $SECONDS -lt 300 ] && timeout 120 python3 experiments/bench_sim.py --out "$OUT/agree" --parts agree3d 2>&1 \
      | grep '^agreement' | cut -c1-1500 | tee -a $log
  [ $SECONDS -lt 300 ] && timeout 100 python3 experiments/diag_mjx.py --variant f64 --n 16 --duration 5.0 2>&1 \
      | grep '^{' | tee "$OUT/diag_mjx_f64.json" | cut -c1-2500 | tee -a $log
  exit
fi
if [ "$part" = quick ]; then
  # issue 19 in under three minutes (a session with little device time left): the fused
  # Pallas cell's MPPI step (first time on a GPU) at K 1024, then paper-config training
  # throughput of the batch-major layer against the node-major one with its hand-written
  # backward, both bf16 (FLOPs per step as in RESULTS.md, not re-counted here)
  timeout 60 python3 experiments/bench_mppi.py --out "$OUT/pallas" --reps 20 --dt 0.02 --H 8 \
      --K 1024 --kinds bilstm --impls pallas,node_major --dtypes bfloat16 --no-roofline 2>&1 \
      | grep '^{\|Error' | cut -c1-600 | tee -a $log
  timeout 150 python3 experiments/bench_model.py --out "$OUT" --latency none --no-roofline \
      --kinds bilstm_bf16_node_major_vjp,bilstm_bf16 2>&1 | grep '^{' | cut -c1-500 | tee -a $log
  exit
fi
if [ "$part" = early_stop ]; then
  # issue 19: the main command with the shipped bilstm_tracking (no training), 1000 random
  # goals and 100 U-shapes (controller=tuned), the jax plant's early stop at the first
  # crossing (eval.early_stop_hold_s=0: the paper's figures), after a 2 s hold (the
  # default) and off (=30: every trial to its end); wall times include the compiles
  C="eval.model=pretrained controller=tuned dataset.cache_dir=/tmp/cache eval.render=false"
  for v in random_goals:0.0 random_goals:30.0 u_shape:0.0 u_shape:30.0 random_goals:2.0; do
    task=${v%%:*} h=${v#*:}
    ( time timeout 200 python3 -m dlo_jax.main +experiment=$task $C eval.early_stop_hold_s=$h \
        hydra.run.dir=/tmp/es_${task}_$h ) 2>&1 | grep -v -i warp | tail -9 | tee -a $log
    cp /tmp/es_${task}_$h/control.json "$OUT/control_${task}_tuned_hold$h.json"
  done
  exit
fi
if [ "$part" = perf ]; then
  # issue 19, most important first: training throughput of the batch-major layer (the
  # package's) against the node-major one with its hand-written backward (no layout
  # kernels between layers), bf16 and float32, with the FLOP rates; device traces of both
  # in bf16 (busy vs idle, kernels per step, the 400 largest kernels); the MPPI step (biLSTM
  # node-major, bf16 and float32) at K 1024 and 4096, H 8, its FLOP rates and the
  # per-shape bound (unrolling the horizon was slower: RESULTS.md, session 6); a trace of
  # the bf16 step with its optimized HLO (where the step's idle 23 % goes)
  timeout 220 python3 experiments/bench_model.py --out "$OUT" --latency none \
      --kinds bilstm_bf16,bilstm_bf16_node_major_vjp,bilstm,bilstm_node_major_vjp 2>&1 \
      | grep '^{' | cut -c1-500 | tee -a $log
  timeout 90 python3 experiments/profile_step.py --what train --dtype bfloat16 --hlo \
      --variant bilstm_bf16_node_major_vjp --out "$OUT" 2>&1 | grep -v -i warp | tail -18 \
      | cut -c1-400 | tee -a $log
  timeout 90 python3 experiments/profile_step.py --what train --dtype bfloat16 --hlo --out "$OUT" 2>&1 \
      | grep -v -i warp | tail -18 | cut -c1-400 | tee -a $log
  timeout 130 python3 experiments/bench_mppi.py --out "$OUT" --reps 20 --dt 0.02 --H 8 \
      --K 1024,4096 --kinds bilstm --impls node_major --dtypes bfloat16,float32 2>&1 \
      | grep '^{' | cut -c1-600 | tee -a $log
  timeout 90 python3 experiments/profile_step.py --what mppi --dtype bfloat16 --K 1024 --H 8 \
      --hlo --out "$OUT" 2>&1 | grep -v -i warp | tail -18 | cut -c1-400 | tee -a $log
  # the fused Pallas cell (experiments/pallas_cell.py; first time on a GPU: its own call,
  # so that a Triton compile error stops nothing else)
  timeout 90 python3 experiments/bench_mppi.py --out "$OUT/pallas" --reps 20 --dt 0.02 --H 8 \
      --K 1024,4096 --kinds bilstm --impls pallas --dtypes bfloat16 --no-roofline 2>&1 \
      | grep '^{\|Error' | cut -c1-600 | tee -a $log
  exit
fi
if [ "$part" = next ]; then
  LAB_EXTRA="model=mlp train.init_from=null train.epochs=20 train.lr=1e-3 train.batch_size=256" \
      bash "$0" lab25 lab_3d_platform
  ( time timeout 300 python3 -m dlo_jax.main +experiment=random_goals model=mlp model.hidden=128 \
      eval.model=pretrained dataset.cache_dir=/tmp/cache eval.render=false \
      hydra.run.dir=/tmp/keep_next/rg_mlp128 ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  cp /tmp/keep_next/rg_mlp128/control.json "$OUT/control_random_goals_mlp128.json"
  timeout 120 python3 experiments/bench_controller.py --out "$OUT" --no-results-md \
      --models mlp_tracking,mlp_tracking_h512,bilstm_tracking --presets hold 2>&1 | tail -3 | cut -c1-300 | tee -a $log
  exit
fi
if [ "$part" = hold_k ]; then  # more samples for the approach: K=$KS on the main command
  KS=${KS:-40}; K=/tmp/keep_hold_k; mkdir -p $K
  C="dataset.cache_dir=/tmp/cache eval.render=false eval.model=pretrained controller.n_samples=$KS"
  if [ "${2:-rg}" = rg ]; then e=random_goals; t=570; else e=u_shape; t=220; fi
  ( time timeout $t python3 -m dlo_jax.main +experiment=$e $C hydra.run.dir=$K/${e}_K$KS ) 2>&1 \
      | grep -v -i warp | tail -8 | tee -a $log
  cp $K/${e}_K$KS/control.json "$OUT/control_${e}_K$KS.json"
  tar czf "$OUT/run_${e}_K$KS.tgz" --exclude='*.npz' -C $K ${e}_K$KS 2>/dev/null
  exit
fi
if [ "$part" = hold ] || [ "$part" = hold2 ] || [ "$part" = hold_sweep ] || [ "$part" = hold3 ] || [ "$part" = hold4 ] || [ "$part" = hold5 ] || [ "$part" = hold6 ] || [ "$part" = hold7 ] || [ "$part" = hold8 ] || [ "$part" = hold9 ]; then
  # issue 29, most important first. hold: the main command with its default controller=hold
  # and the shipped bilstm_tracking (100 U-shapes, then 1000 random goals), then hold's
  # candidates side by side on the U (tune_controller, experiments/hold_variants.json);
  # hold_sweep: hold-mode candidates with bilstm_tracking; hold2: the main command's 1000
  # random goals, then the simulator as the model (100 U, 100 random goals, 20 s) in the
  # time left. HOLD_OVR: extra overrides for the main commands. Every run
  # directory (control.json, trials.csv, plots) goes into one runs_<part>.tgz as it ends
  C="dataset.cache_dir=/tmp/cache eval.render=false eval.model=pretrained ${HOLD_OVR:-}"
  K=/tmp/keep_$part; mkdir -p $K
  keep() { tar czf "$OUT/runs_$part.tgz" -C $K . 2>/dev/null; }
  main_run() {  # NAME TIMEOUT_S ARGS...: the main command, its run dir kept
    local name=$1 t=$2; shift 2
    ( time timeout "$t" python3 -m dlo_jax.main "$@" $C hydra.run.dir=$K/$name ) 2>&1 \
        | grep -v -i warp | tail -8 | tee -a $log
    keep
  }
  if [ "$part" = hold_sweep ]; then  # hold's hold-mode candidates with bilstm_tracking
    tune 260 8 --model pretrained:bilstm_tracking --preset hold --trials 100 --max-time 20 \
        --variants @experiments/hold_variants2.json --out $K/tune_u --series
    keep
    tune 300 8 --model pretrained:bilstm_tracking --preset hold --trials 200 --max-time 20 \
        --task random_goals --variants @experiments/hold_variants2.json --out $K/tune_rg
    keep
  elif [ "$part" = hold3 ]; then  # controller.hold_to_ref beside hold
    main_run random_goals_to_ref 300 +experiment=random_goals controller.hold_to_ref=true
    V='[{"name": "hold"}, {"name": "to_ref", "hold_to_ref": true}]'
    [ $SECONDS -lt 400 ] && tune $((520 - SECONDS)) 4 --model oracle --preset hold --task random_goals \
        --trials 100 --max-time 20 --variants "$V" --out $K/tune_or
    keep
    [ $SECONDS -lt 480 ] && tune $((570 - SECONDS)) 4 --model pretrained:bilstm_tracking --preset hold \
        --trials 100 --max-time 20 --variants "$V" --out $K/tune_u
  elif [ "$part" = hold8 ]; then  # the plan library: the main commands, the oracle on the U
    main_run random_goals 330 +experiment=random_goals
    main_run u_shape 170 +experiment=u_shape
    [ $SECONDS -lt 400 ] && tune $((585 - SECONDS)) 4 --model oracle --preset hold --trials 100 \
        --max-time 20 --out $K/tune_ou
  elif [ "$part" = hold9 ]; then  # the oracle's random goals; the preset without the library
    tune 230 4 --model oracle --preset hold --task random_goals --trials 100 --max-time 20 \
        --out $K/tune_org
    keep
    [ $SECONDS -lt 260 ] && main_run random_goals_no_ramps $((585 - SECONDS)) \
        +experiment=random_goals 'controller.hold_ramps=[]' controller.hold_tol_weight=0
  elif [ "$part" = hold7 ]; then  # the oracle on the U with the preset (hold_to_ref on)
    tune 230 4 --model oracle --preset hold --trials 100 --max-time 20 --out $K/tune_ou
  elif [ "$part" = hold6 ]; then  # the ramp's hold with more noise, or a later exit
    V='[{"name": "to_ref"}, {"name": "noise x0.02", "hold_noise_scale": 0.02}, {"name": "exit 4 cm", "hold_exit": 0.04}]'
    tune 400 6 --model pretrained:bilstm_tracking --preset hold --task random_goals \
        --trials 100 --max-time 20 --variants "$V" --out $K/tune_rg
  elif [ "$part" = hold5 ]; then  # the random goals' baseline on the same code and card kind
    main_run random_goals_hold 330 +experiment=random_goals controller.hold_to_ref=false
  elif [ "$part" = hold4 ]; then  # the U through the main command with and without it
    main_run u_shape_to_ref 170 +experiment=u_shape controller.hold_to_ref=true
    main_run u_shape 170 +experiment=u_shape
    [ $SECONDS -lt 420 ] && tune $((570 - SECONDS)) 4 --model oracle --preset hold --task random_goals \
        --trials 100 --max-time 20 --variants '[{"name": "to_ref", "hold_to_ref": true}]' --out $K/tune_or
  elif [ "$part" = hold ]; then
    main_run u_shape 200 +experiment=u_shape
    main_run random_goals 330 +experiment=random_goals
    [ $SECONDS -lt 450 ] && tune $((540 - SECONDS)) 8 --model pretrained:bilstm_tracking --preset hold \
        --trials 100 --max-time 20 --variants @experiments/hold_variants.json --out $K/tune
  else
    main_run random_goals 330 +experiment=random_goals
    [ $SECONDS -lt 380 ] && tune $((560 - SECONDS)) 4 --model oracle --preset hold --trials 100 --max-time 20 --out $K/tune
    keep
    [ $SECONDS -lt 400 ] && tune $((560 - SECONDS)) 4 --model oracle --preset hold --task random_goals --trials 100 --max-time 20 --out $K/tune
  fi
  keep
  exit
fi
if [ "$part" = headline ]; then
  # the main command on the GPU as a user runs it: the tracking data with the corrected
  # step, the paper model fine-tuned on it (10 epochs; this is the retrained bilstm_tracking,
  # exported), 100 U-shape trials on the equilibrium target with held success; then the
  # same with controller=tuned on the cached model
  ( time timeout 420 python3 -m dlo_jax.main +experiment=u_shape dataset.cache_dir=/tmp/cache \
      eval.render=false hydra.run.dir=/tmp/u ) 2>&1 | grep -v -i warp | tail -14 | tee -a $log
  cp /tmp/u/control.json "$OUT/control_u_shape_paper_sim.json"; cp /tmp/u/train.json "$OUT/train_tracking.json"
  timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/u/train.json \
      --out "$OUT" --name bilstm_tracking --dtype bfloat16 2>&1 | tail -1 | tee -a $log
  ( time timeout 90 python3 -m dlo_jax.main +experiment=u_shape controller=tuned dataset.cache_dir=/tmp/cache \
      eval.render=false hydra.run.dir=/tmp/ut ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  cp /tmp/ut/control.json "$OUT/control_u_shape_tuned.json"
  exit
fi
if [ "$part" = headline2 ]; then
  # random goals through the main command (1000 trials) with the paper preset and tuned;
  # the dataset and model are regenerated/retrained here (a fresh machine), then the MLP
  ( time timeout 330 python3 -m dlo_jax.main +experiment=random_goals dataset.cache_dir=/tmp/cache \
      eval.render=false hydra.run.dir=/tmp/r ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  cp /tmp/r/control.json "$OUT/control_random_goals_paper_sim.json"
  ( time timeout 150 python3 -m dlo_jax.main +experiment=random_goals controller=tuned dataset.cache_dir=/tmp/cache \
      eval.render=false hydra.run.dir=/tmp/rt ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  cp /tmp/rt/control.json "$OUT/control_random_goals_tuned.json"
  exit
fi
if [ "$part" = arm ]; then
  # the Panda in the loop (docs/robot.md): 100 U-shape trials with the shipped bilstm_tracking
  # on the ideal TCP, through the one-way jax arm, and with the law fitted to the arm; then
  # 1000 random goals the same three ways
  C="dataset.cache_dir=/tmp/cache eval.render=false"
  ARM="sim.robot=panda sim.integrator=implicitfast sim.backend=jax"
  for task in u_shape random_goals; do
    n=100; [ $task = random_goals ] && n=1000
    for v in "ideal:sim.backend=jax" "panda:$ARM" "panda_fit:$ARM controller.tcp_law=panda"; do
      name=${v%%:*}; args=${v#*:}
      ( time timeout 200 python3 -m dlo_jax.main +experiment=$task $args eval.model=pretrained \
          eval.n_trials=$n $C hydra.run.dir=/tmp/arm/${task}_$name ) 2>&1 | grep -v -i warp \
          | tail -6 | tee -a $log
      cp /tmp/arm/${task}_$name/control.json "$OUT/control_${task}_arm_$name.json"
    done
  done
  exit
fi
if [ "$part" = arm_model ]; then
  # a model trained with the arm: 120 tracking trajectories through the arm (C MuJoCo and
  # mink, one after another: ~3.2 s each), the paper model fine-tuned on them; U-shape with
  # it through the arm and on the ideal TCP
  C="dataset.cache_dir=/tmp/cache eval.render=false"
  ARM="sim.robot=panda sim.integrator=implicitfast"
  N="dataset=tracking dataset.n_trajectories=120 dataset.shard_size=120"
  ( time timeout 480 python3 -m dlo_jax.main +experiment=generate $N $ARM sim.backend=mujoco \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/arm/gen ) 2>&1 | grep -v -i warp | tail -3 | tee -a $log
  ( time timeout 400 python3 -m dlo_jax.main +experiment=u_shape $ARM sim.backend=jax $N \
      eval.model=train eval.n_trials=100 $C hydra.run.dir=/tmp/arm/u_armmodel ) 2>&1 \
      | grep -v -i warp | tail -6 | tee -a $log
  cp /tmp/arm/u_armmodel/control.json "$OUT/control_u_shape_arm_armmodel.json"
  CK=$(python3 -c "import json;print(json.load(open('/tmp/arm/u_armmodel/train.json'))['checkpoint_dir'])")
  ( time timeout 200 python3 -m dlo_jax.main +experiment=u_shape sim.backend=jax checkpoint=$CK \
      eval.n_trials=100 $C hydra.run.dir=/tmp/arm/u_ideal_armmodel ) 2>&1 | grep -v -i warp \
      | tail -6 | tee -a $log
  cp /tmp/arm/u_ideal_armmodel/control.json "$OUT/control_u_shape_ideal_armmodel.json"
  exit
fi
if [ "$part" = lab ]; then
  # the lab scenarios (docs/lab_scenarios.md, docs/control_3d.md): each generates its own
  # dataset and fine-tunes (3D: trains) its model on the first call, then the trials with
  # paper_exp; lab_table.md beside each control.json. 100 trials of 90 s take more than
  # one call (RESULTS.md, "Where a step's time goes"): LAB_TRIALS trials per call
  # (default 25) with controller.seed=LAB_SEED (default 0), so that calls with seeds 0..3
  # together make 100 trials
  shift
  n=${LAB_TRIALS:-25}; seed=${LAB_SEED:-0}
  for s in ${@:-lab_2d_cable lab_wire lab_3d_platform}; do
    d=/tmp/lab/${s}_s$seed
    ( time timeout 560 python3 -m dlo_jax.main +experiment=$s dataset.cache_dir=/tmp/cache \
        eval.n_trials=$n controller.seed=$seed eval.render=false hydra.run.dir=$d ) 2>&1 \
        | grep -v -i warp | tail -12 | tee -a $log
    cp $d/control.json "$OUT/control_${s}_s$seed.json"; cp $d/lab_table.md "$OUT/lab_table_${s}_s$seed.md"
  done
  exit
fi
if [ "$part" = lab25 ] || [ "$part" = lab_mlp ]; then
  s=$2; n=${LAB_TRIALS:-25}; d=/tmp/lab/$s; mlp="model=mlp train.init_from=null train.epochs=20 train.lr=1e-3 train.batch_size=256"
  case $s in lab_2d_cable) c=lab_cable;; lab_wire) c=lab_wire;; lab_3d_platform) c=lab_3d_platform;;
    *) echo "$part: unknown scenario $s"; exit 2;; esac
  if [ "$part" = lab_mlp ]; then  # the MLP a CPU runs, trained on the scenario's dataset
    ( time timeout 200 python3 -m dlo_jax.main +experiment=$s stage=train $mlp \
        dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/mlp_$s ) 2>&1 | grep -v -i warp | tail -6 | tee -a $log
    timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/mlp_$s/train.json \
        --out "$OUT" --name mlp_$c --dtype bfloat16 2>&1 | tail -1 | cut -c1-300 | tee -a $log
    exit
  fi
  # data and the biLSTM (most of 6 min 40 s on an H100 for a planar scenario), then the trials;
  # lab_3d_platform's 30 epochs from scratch outlast a call: LAB_EXTRA="model=mlp ..."
  ( time timeout 560 python3 -m dlo_jax.main +experiment=$s dataset.cache_dir=/tmp/cache \
      eval.n_trials=$n eval.render=false ${LAB_EXTRA:-} hydra.run.dir=$d ) 2>&1 \
      | grep -v -i warp | tail -14 | tee -a $log
  cp $d/control.json "$OUT/control_${s}.json"; cp $d/lab_table.md "$OUT/lab_table_${s}.md"
  cp $d/train.json "$OUT/train_${s}.json"
  exit
fi
if [ "$part" = generalist ]; then
  # one model for every planar cable (docs/model.md, "Conditioned on the cable"): the full
  # dataset=randomized (10,000 planar cables, generated in the first run), the paper config
  # trained GEN_EPOCHS epochs (default 10: both fit one call; the same command with more
  # epochs resumes from the checkpoints), once
  # unconditioned and once told the five planar cable parameters; their checkpoints
  # under /tmp/cache/models, named in train_generalist_{uncond,cond}.json
  e=${GEN_EPOCHS:-10}
  for v in "uncond:[]:320" "cond:[radius,bending_stiffness,damping,density,rest_curvature]:250"; do
    name=${v%%:*}; c=${v#*:}; t=${c##*:}; c=${c%:*}
    ( time timeout $t python3 -m dlo_jax.main +experiment=train dataset=randomized \
        model.condition="$c" train.epochs=$e dataset.cache_dir=/tmp/cache \
        hydra.run.dir=/tmp/gen_$name ) 2>&1 | grep -v -i warp | tail -10 | tee -a $log
    cp /tmp/gen_$name/train.json "$OUT/train_generalist_$name.json"
    cp /tmp/gen_$name/eval_model.json "$OUT/eval_model_generalist_$name.json"
  done
  exit
fi
if [ "$part" = generalist_eval ]; then
  # the two generalists of `generalist` on lab scenarios ($2..., default the planar two),
  # LAB_TRIALS trials each (default 25) with controller.seed=LAB_SEED (default 0), beside
  # the scenario's own model (`lab`, same trials)
  shift
  n=${LAB_TRIALS:-25}; seed=${LAB_SEED:-0}
  for s in ${@:-lab_2d_cable lab_wire}; do
    for name in uncond cond; do
      ck=$(python3 -c "import json;print(json.load(open('/tmp/gen_$name/train.json'))['checkpoint_dir'])")
      d=/tmp/lab/${s}_gen_${name}_s$seed
      ( time timeout 280 python3 -m dlo_jax.main +experiment=$s checkpoint=$ck \
          eval.n_trials=$n controller.seed=$seed dataset.cache_dir=/tmp/cache eval.render=false \
          hydra.run.dir=$d ) 2>&1 | grep -v -i warp | tail -10 | tee -a $log
      cp $d/control.json "$OUT/control_${s}_gen_${name}_s$seed.json"
    done
  done
  exit
fi
if [ "$part" = randomized ]; then
  # domain randomization (docs/data.md): generation throughput with and without it (the
  # planar jax step, 4096 trajectories per call, 3 alternations), then the full
  # dataset=randomized (10,000 planar trajectories; the host compiles a cable each) and
  # its 500-trajectory platform variant on C MuJoCo (spatial: the jax step takes one cable)
  timeout 240 python3 experiments/bench_randomize.py --backends jax --n 4096 --batch 4096 \
      --repeat 3 2>&1 | grep '^{' | tee -a $log
  ( time timeout 150 python3 -m dlo_jax.main +experiment=generate dataset=randomized \
      sim.backend=jax dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen_dr ) 2>&1 \
      | grep -v -i warp | tail -3 | tee -a $log
  ( time timeout 150 python3 -m dlo_jax.main +experiment=generate dataset=randomized \
      dataset.n_trajectories=500 sim.model=spatial sim.backend=mujoco \
      dataset.randomize.rest_curvature=[] dataset.randomize.gravity=[9.81,9.81] \
      dataset.randomize.clamp_height=[0.0,0.07] dataset.randomize.shear_ratio=[0.25,0.6] \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen_dr3d ) 2>&1 \
      | grep -v -i warp | tail -3 | tee -a $log
  exit
fi
if [ "$part" = retrain ]; then
  # the tracking data with the corrected planar step (new hash), the shipped tracking
  # models retrained as before: biLSTM fine-tuned from bilstm_paper 10 epochs, MLP 20 epochs
  ( time timeout 100 python3 -m dlo_jax.main +experiment=generate dataset=tracking sim.backend=jax \
      sim.mjx_batch=10000 dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 \
      | grep -v -i warp | tail -3 | tee -a $log
  ( time timeout 330 python3 -m dlo_jax.main +experiment=train dataset=tracking train.init_from=pretrained \
      train.epochs=10 sim.backend=jax sim.mjx_batch=10000 dataset.cache_dir=/tmp/cache \
      hydra.run.dir=/tmp/trk ) 2>&1 | grep -v -i warp | tail -9 | tee -a $log
  timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/trk/train.json \
      --out "$OUT" --name bilstm_tracking --dtype bfloat16 2>&1 | tail -1 | tee -a $log
  ( time timeout 120 python3 -m dlo_jax.main +experiment=train dataset=tracking model=mlp \
      train.epochs=20 train.lr=1e-3 train.batch_size=256 sim.backend=jax dataset.cache_dir=/tmp/cache \
      hydra.run.dir=/tmp/mlp ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/mlp/train.json \
      --out "$OUT" --name mlp_tracking --dtype bfloat16 2>&1 | tail -1 | tee -a $log
  exit
fi
if [ "$part" = diag ]; then
  # the first second agreed in f32 and f64 alike (session 5); the 356 mm came over 5 s
  timeout 200 python3 experiments/diag_mjx.py --variant f32 --n 16 --duration 5.0 2>&1 \
      | grep -v -i warp | tail -3 | tee -a $log
  timeout 200 python3 experiments/bench_model.py --out "$OUT" 2>&1 | grep '^{'
  exit
fi
if [ "$part" = short ] || [ "$part" = bench ] || [ "$part" = loop ]; then
  # the essentials of speed + closed_loop in one call, most important first
  # (bench = the three benchmarks only, loop = the closed-loop runs only)
  if [ "$part" != loop ]; then
  timeout 100 python3 experiments/bench_model.py --out "$OUT" --latency none \
      --kinds bilstm,bilstm_autodiff 2>&1 | grep '^{' | cut -c1-300 | tee -a $log
  timeout 70 python3 experiments/bench_mppi.py --out "$OUT" --reps 10 --dt 0.02 --H 8 \
      --K 1024,4096 --dtypes bfloat16,float32 2>&1 | grep '^{' | tee -a $log
  timeout 80 python3 experiments/bench_sim.py --out "$OUT" --parts jax,c 2>&1 \
      | grep '^{' | cut -c1-300 | tee -a $log
  fi
  [ "$part" = bench ] && exit
  tune 100 3 --model pretrained:bilstm_tracking --trials 100 --preset tuned --out "$OUT" \
      --variants '[{"name": "tuned"}, {"name": "tuned bf16", "model_dtype": "bfloat16"}]'
  tune 300 2 --model pretrained:bilstm_tracking --trials 1000 --task random_goals --preset tuned \
      --out "$OUT" --variants '[{"name": "tuned bf16", "model_dtype": "bfloat16"}]'
  tune 200 2 --model pretrained:bilstm_tracking --trials 100 --preset paper_exp --out "$OUT/exp" \
      --variants '[{"name": "paper_exp bf16", "model_dtype": "bfloat16"}]'
  exit
fi
if [ "$part" = train_speed ]; then
  # training throughput, paper config: the package's layer (hand-written backward), AdamW on
  # one flat vector, the node-major layout through autodiff, bf16 arithmetic; then the
  # first two with CUDA-graph command buffers
  timeout 200 python3 experiments/bench_model.py --out "$OUT" --latency none \
      --kinds bilstm,bilstm_flat_adamw,bilstm_node_major,bilstm_bf16 2>&1 | grep '^{' | cut -c1-400 | tee -a $log
  cb="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL"
  XLA_FLAGS="$cb" timeout 120 python3 experiments/bench_model.py --out "$OUT/cmdbuf" \
      --kinds bilstm,bilstm_flat_adamw --latency none 2>&1 | grep '^{' | cut -c1-400 | tee -a $log
  exit
fi
if [ "$part" = bf16_train ]; then
  # the paper config trained from scratch for $2 epochs in bfloat16 and in float32, same
  # seed $3 (12 epochs: ~7 min on an H100 with the data generated, ~6 min with it cached)
  e=${2:-1}; seed=${3:-0}
  ( time timeout 100 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -3 | tee -a $log
  for d in bfloat16 float32; do
    # an epoch: ~14 s in float32 (H100, H200), ~11 s in bf16 (H100); plus compile and eval
    ( time timeout $((90 + e * 18)) python3 -m dlo_jax.main +experiment=train train.epochs=$e \
        train.seed=$seed train.compute_dtype=$d dataset.cache_dir=/tmp/cache \
        hydra.run.dir=/tmp/${d}_$seed ) 2>&1 | grep -v -i warp | tail -9 | tee -a $log
    cp /tmp/${d}_$seed/train.json "$OUT/train_paper_${d}_seed$seed.json"
  done
  exit
fi
if [ "$part" = issue3 ]; then
  # the k-step loss on the full paper data first (1 epoch each), then the throughput variants
  bash "$0" rollout_steps 1 5
  bash "$0" train_speed
  exit
fi
if [ "$part" = speed ]; then
  # training throughput: hand-written backward (default) vs autodiff vs bf16 vs flax's
  # cells; then the default once more with CUDA-graph command buffers for while loops
  timeout 240 python3 experiments/bench_model.py --out "$OUT" --latency bilstm \
      --kinds bilstm,bilstm_autodiff,bilstm_bf16,bilstm_flax 2>&1 | grep '^{' | tee -a $log
  cb="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL"
  XLA_FLAGS="$cb" timeout 90 python3 experiments/bench_model.py --out "$OUT/cmdbuf" \
      --kinds bilstm --latency none 2>&1 | grep '^{' | tee -a $log
  # MPPI latency: the bf16 grid, float32 beside it at the sizes that matter
  timeout 110 python3 experiments/bench_mppi.py --out "$OUT" --reps 10 --dt 0.02 \
      --dtypes bfloat16 2>&1 | grep '^{' | tee -a $log
  timeout 50 python3 experiments/bench_mppi.py --out "$OUT/f32" --reps 10 --dt 0.02 --H 8 \
      --K 1024,4096 2>&1 | grep '^{' | tee -a $log
  # the jax backend (articulated-body solves) vs the threaded C rollout, and agreement
  timeout 110 python3 experiments/bench_sim.py --out "$OUT" --parts jax,c,agree \
      --agree-backends jax 2>&1 | grep '^{\|^agreement' | cut -c1-400 | tee -a $log
  exit
fi
if [ "$part" = mlp ]; then
  # MPPI latency of the biLSTM's two layouts (and the horizon scan unrolled), then the MLP
  # (the paper's "faster model") trained on the full tracking dataset, exported, timed
  e=${2:-20}
  timeout 120 python3 experiments/bench_mppi.py --out "$OUT/layout" --reps 10 --dt 0.02 --H 8 \
      --K 1024 --dtypes bfloat16 --impls batch_major,node_major --unroll 1,8 2>&1 | grep '^{' | tee -a $log
  timeout 60 python3 experiments/bench_mppi.py --out "$OUT/layout2" --reps 10 --dt 0.02 --H 8 \
      --K 1024,4096 --dtypes float32 --impls node_major 2>&1 | grep '^{' | tee -a $log
  ( time timeout 100 python3 -m dlo_jax.main +experiment=generate dataset=tracking sim.backend=jax \
      sim.mjx_batch=10000 dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 \
      | grep -v -i warp | tail -3 | tee -a $log
  ( time timeout 200 python3 -m dlo_jax.main +experiment=train dataset=tracking model=mlp \
      train.epochs=$e train.lr=1e-3 train.batch_size=256 dataset.cache_dir=/tmp/cache \
      hydra.run.dir=/tmp/mlp ) 2>&1 | grep -v -i warp | tail -8 | tee -a $log
  cp /tmp/mlp/train.json "$OUT/train_mlp_tracking.json"
  timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/mlp/train.json \
      --out "$OUT" --name mlp_tracking 2>&1 | tail -1 | tee -a $log
  timeout 60 python3 experiments/bench_mppi.py --out "$OUT" --reps 10 --dt 0.02 --H 8 \
      --K 1024,4096 --kinds mlp 2>&1 | grep '^{' | tee -a $log
  exit
fi
if [ "$part" = mlp_loop ]; then
  # closed loop with the shipped MLP (dlo_jax/pretrained/mlp_tracking.*), controller=tuned
  tune 150 2 --model pretrained:mlp_tracking --trials 100 --preset tuned --out "$OUT" \
      --variants '[{"name": "tuned mlp"}]'
  tune 280 2 --model pretrained:mlp_tracking --trials 1000 --task random_goals --preset tuned \
      --out "$OUT" --variants '[{"name": "tuned mlp"}]'
  exit
fi
if [ "$part" = rollout_steps ]; then
  # k-step loss on the full paper dataset: the shipped paper model fine-tuned for $2
  # epochs with rollout_steps=1 and with rollout_steps=$3, same start, same data
  e=${2:-2}; k=${3:-5}
  ( time timeout 100 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -3 | tee -a $log
  for r in 1 $k; do
    ( time timeout 400 python3 -m dlo_jax.main +experiment=train train.init_from=pretrained \
        train.epochs=$e train.rollout_steps=$r dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/k$r ) \
        2>&1 | grep -v -i warp | tail -9 | tee -a $log
    cp /tmp/k$r/train.json "$OUT/train_paper_k$r.json"
  done
  exit
fi
if [ "$part" = tracking ]; then
  budget=${2:-180}
  # the paper epoch takes ~14-16 s on an H100/H200 (RESULTS.md); the remaining time is eval
  epochs=$(( budget / 17 )); [ $epochs -lt 1 ] && epochs=1
  ( time timeout $((budget + 150)) python3 -m dlo_jax.main +experiment=train dataset=tracking train.init_from=pretrained \
      train.epochs=$epochs sim.backend=jax sim.mjx_batch=10000 dataset.cache_dir=/tmp/cache \
      hydra.run.dir=/tmp/trk ) 2>&1 | grep -v -i warp | tail -12 | tee -a $log
  cp /tmp/trk/train.json "$OUT/train_tracking.json"
  ck=$(python3 -c "import json; print(json.load(open('/tmp/trk/train.json'))['checkpoint_dir'])")
  tune 200 3 --model pretrained --trials 100 --out "$OUT"
  tune 250 4 --model "$ck" --trials 100 --out "$OUT" \
      --variants '[{"name": "paper_sim"}, {"name": "K100", "n_samples": 100}]'
  tune 200 3 --model "$ck" --trials 1000 --task random_goals --out "$OUT"
  exit
fi
k=${2:-1}; budget=${3:-250}
timeout 120 python3 experiments/bench_model.py --out "$OUT" --kinds bilstm 2>&1 | grep '^{' | tee -a $log
epochs=$(python3 -c "
import json; r = json.load(open('$OUT/bench_model.json'))['train'][0]
# the paper epoch is 8000 x 250 samples; k-step loss costs ~k times more
print(max(1, min(50, int($budget / (r['paper_epoch_s'] * $k * 1.15)))))")
echo "epochs that fit in ${budget}s: $epochs" | tee -a $log
( time timeout 100 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
    dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -4 | tee -a $log
( time timeout $((budget + 90)) python3 -m dlo_jax.main +experiment=train train.rollout_steps=$k \
    train.epochs=$epochs dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/train ) 2>&1 \
    | grep -v -i warp | tail -9 | tee -a $log
cp /tmp/train/train.json "$OUT/train.json"; cp /tmp/train/eval_model.png "$OUT/eval_model.png"
timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/train/train.json \
    --out "$OUT" --name bilstm_paper 2>&1 | tail -2 | tee -a $log
ck=$(python3 -c "import json; print(json.load(open('/tmp/train/train.json'))['checkpoint_dir'])")
for task in u_shape random_goals; do
  ( time timeout 150 python3 -m dlo_jax.main +experiment=$task checkpoint=$ck sim.backend=jax \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/$task ) 2>&1 | grep -v -i warp | tail -7 | tee -a $log
  python3 -c "
import json; d = json.load(open('/tmp/$task/control.json'))
print('$task', json.dumps({k: d[k] for k in ('success_rate', 'n_success', 'n_trials', 'mean_time_s', 'trials_wall_s', 'final_max_err_cm_mean', 'n_plant_diverged')}))" | tee -a $log
done
timeout 150 python3 experiments/bench_mppi.py --out "$OUT" --reps 10 2>&1 | grep '^{' | tee -a $log
