#!/usr/bin/env bash
# Re-runs the README's results table from nothing: records the scripted demonstrations, trains
# every headline policy with fixed seeds, evaluates it in closed loop on episodes whose seeds are
# disjoint from every demo, and writes the table.
#
#   scripts/reproduce.sh                 # every row, training seeds 0 1 2
#   scripts/reproduce.sh --quick         # smoke check: ProMP, DMP and BC on the transfer cube, seed 0
#   scripts/reproduce.sh act_transfer_cube bc_transfer_cube   # some rows
#   scripts/reproduce.sh --list          # the rows, with their configs
#   scripts/reproduce.sh --readme ...    # also write the table into README.md's results block
#
# Seeds: training seed S (`run.seed = S`) learns from demos recorded with `mimic record --seed
# 1000*S` (episode i of them uses seed 1000*S + i), so each training seed also sees other demos.
# Every row is evaluated with `mimic eval sim --seed $EVAL_SEED` (default 0): evaluation episode
# seeds are offset by 2^40 from recording seeds, so they never meet a demo. ALOHA rows run 50
# evaluation episodes, the particle rows 100 (as the IBC paper).
#
# Environment: SEEDS ("0 1 2"), OUT (checkpoints/reproduce), EVAL_SEED (0), STEPS (overrides
# train.steps of every neural row: for trying the script, not for the table), WORKERS (2: worker
# processes of `eval sim` and of camera `record`; any count gives the same episodes and the same
# dataset bytes), MIMIC_BIN (a built `mimic` to use instead of building one; a long run then stays
# on one binary while you build), RESULTS (where the records go; see below).
#
# Each piece is kept as it finishes (datasets are written whole or not at all, a run is marked done
# when `mimic train` exits 0, each evaluation is one JSON file), so a second call does only what
# is missing, and a run that was interrupted resumes from its last checkpoint. Each finished
# evaluation also becomes a small record in RESULTS (results/reproduce/, committed: the figures,
# per-episode outcomes, training time and the resolved config), and the table is rebuilt from
# every record there, so rows measured on earlier machines stay in it: OUT/results.json and
# OUT/results.md (and README.md's results block with --readme). With --quick, STEPS or another
# EVAL_SEED the records go to OUT/records instead, and leave the committed table alone.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

OUT=${OUT:-checkpoints/reproduce}
SEEDS=${SEEDS:-0 1 2}
EVAL_SEED=${EVAL_SEED:-0}
STEPS=${STEPS:-}
WORKERS=${WORKERS:-2}
RESULTS_DEFAULT=results/reproduce

# name | dataset kind | config | eval episodes | extra `eval sim` arguments | extra `train` --set KEY=VALUE
#   | row whose runs this row evaluates instead of training its own (empty: its own runs)
#   | `mimic dagger` arguments (empty: trained by `mimic train`; else the row's run is a DAgger run
#     on those demos, and its last round's policy is the one evaluated)
#   | for a DAgger row, the row whose finished run of the same seed is its round 0 (copied in as
#     round_00/ instead of training it again: the same config, data and seed)
# Rows are listed cheapest first; the last ones are levers of the insertion study (issue 21). A row
# that names another row's runs is an evaluation-only lever: the same checkpoints, the same
# evaluation episodes, another way of acting, so the two rows compare episode by episode.
# Camera ACT on insertion acts with temporal ensembling (one action a step, m = 0.01).
ENSEMBLED="--render-quality fast --set policy.n_action_steps=1 --set policy.temporal_ensemble_coeff=0.01"
# The camera DAgger rows' training: the group-norm model of act_insertion_gn_demos100, acting
# ensembled in the rollouts as in evaluation, rendered as the demos were.
GN_DAGGER="policy.backbone_norm=group_norm train.steps=10000 policy.n_action_steps=1 policy.temporal_ensemble_coeff=0.01 dagger.render_quality=fast"
ROWS=(
  "promp_transfer_cube|tc_state|configs/promp_transfer_cube.toml|50|"
  "dmp_transfer_cube|tc_state|configs/dmp_transfer_cube.toml|50|"
  "promp_insertion|ins_state|configs/promp_insertion.toml|50|"
  "dmp_insertion|ins_state|configs/dmp_insertion.toml|50|"
  "bc_transfer_cube|tc_state|configs/bc_transfer_cube.toml|50|"
  "bc_particle_8d|particle_8d|configs/bc_particle.toml|100|--dims 8"
  "ibc_langevin_particle_8d|particle_8d|configs/ibc_langevin_particle.toml|100|--dims 8"
  "act_transfer_cube|tc_cam96|configs/act_transfer_cube.toml|50|--render-quality fast"
  "act_state_transfer_cube|tc_state|configs/act_state_transfer_cube.toml|50|"
  "act_state_insertion|ins_state|configs/act_state_insertion.toml|50|"
  "act_insertion|ins_cam96|configs/act_insertion.toml|50|$ENSEMBLED"
  "act_insertion_chunk25|ins_cam96|configs/act_insertion.toml|50|--render-quality fast||act_insertion"
  "act_state_insertion_demos100|ins_state100|configs/act_state_insertion.toml|50|"
  "act_insertion_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED"
  "act_insertion_shift4|ins_cam96|configs/act_insertion.toml|50|$ENSEMBLED|train.augment_shift=4"
  # A trained group norm in the camera ACT's trunk (the frozen batch norm is the identity in a
  # trunk trained from scratch): 3x fewer steps to 90% on the transfer cube.
  "act_insertion_gn_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000"
  # More demos again: 200 on insertion (the lever that took 50 demos' 29% to 100 demos' 55%), the
  # group-norm trunk, 20000 steps (about 2 passes over the frames, as 10000 steps were on 100).
  "act_insertion_gn_demos200|ins_cam96_200|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=20000"
  # DART on insertion's camera demos: the open-loop expert's executed actions perturbed by 0.01
  # rad (its clean actions recorded), 120 episodes so that about as many are kept as of the 100
  # clean ones; the model and steps of act_insertion_gn_demos100, which it pairs with.
  "act_insertion_gn_dart001|ins_cam96_dart001|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000"
  # Demos of the re-planning expert (it decides from every state; 50/50 on the evaluation
  # episodes where the open-loop plan inserts 45/50); the model and steps of act_insertion_gn_demos100.
  "act_insertion_gn_replan_demos100|ins_cam96_100_replan|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000"
  # DART with the re-planning expert: 0.005 rad, which it takes without a failure (50/50 on the
  # evaluation episodes, where the open-loop plan falls to 41/50); its labels are recoveries.
  "act_insertion_gn_replan_dart0005|ins_cam96_100_replan_dart0005|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000"
  # The group-norm ACT of configs/act_transfer_cube_fast.toml on the table's own camera demos,
  # its warmup-cosine schedule twice as long (configs/act_transfer_cube_gn.toml): the cube's 95%.
  "act_transfer_cube_gn10k|tc_cam96|configs/act_transfer_cube_gn.toml|50|--render-quality fast"
  # Its exportable twin (issue 32): ResNet18 with frozen batch norm, the trunk LeRobot builds, in
  # place of the small group-norm trunk; the same demos, schedule, steps and evaluation episodes.
  "act_transfer_cube_r18_10k|tc_cam96|configs/act_transfer_cube_gn.toml|50|--render-quality fast|policy.backbone=resnet18 policy.backbone_norm=frozen_batch_norm"
  "bc_transfer_cube_dart002|tc_state_dart002|configs/bc_transfer_cube.toml|50|"
  "bc_transfer_cube_dart003|tc_state_dart003|configs/bc_transfer_cube.toml|50|"
  # The re-planning expert (issue 32): DART with its labels, DAgger with it, both.
  "bc_transfer_cube_dart_replan002|tc_state_dart_replan002|configs/bc_transfer_cube.toml|50|"
  "bc_transfer_cube_dagger|tc_state|configs/bc_transfer_cube.toml|50||||--rounds 3 --episodes 20 --beta 0.5"
  "bc_transfer_cube_dart_dagger|tc_state_dart_replan002|configs/bc_transfer_cube.toml|50||||--rounds 3 --episodes 20 --beta 0.5"
  # DAgger labelled by the hybrid expert: the demos' own plan on it, re-planning off it.
  "bc_transfer_cube_dagger_hybrid|tc_state|configs/bc_transfer_cube.toml|50||||--rounds 3 --episodes 20 --beta 0.5 --expert hybrid"
  # DART and DAgger both: the hybrid expert's DAgger from the open-loop expert's DART demos
  # (bc_transfer_cube_dart002's data); it pairs with that row and with the one above.
  "bc_transfer_cube_dart_dagger_hybrid|tc_state_dart002|configs/bc_transfer_cube.toml|50||||--rounds 3 --episodes 20 --beta 0.5 --expert hybrid"
  # The camera ACT on insertion through DAgger with the hybrid expert: the group-norm model of
  # act_insertion_gn_demos100 (10000 steps a round, from scratch), acting with temporal ensembling
  # in its rollouts as in its evaluation; 2 rounds of 20 rollouts, each round scored on 20 episodes.
  "act_insertion_gn_dagger_hybrid|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER||--rounds 2 --episodes 20 --beta 0.5 --expert hybrid --eval-episodes 20"
  # Takeover DAgger: each rollout's policy drives alone to a step in 180..=320 (the grasp is
  # closed by 220; the carry and the push together follow), where the re-planning expert takes
  # over; only its successful part is kept, so every chunk of actions ACT learns from is one the
  # expert executed from a state the policy reached. The model of the row above; its round 0 is
  # trained as that row's is (the same config, data and seed).
  "act_insertion_gn_dagger_takeover|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER||--rounds 1 --episodes 40 --takeover 180:320 --eval-episodes 20"
  # A second takeover round of 40 on the row above: its rounds 0 and 1 are that row's (the same
  # config, data and seeds), then the round-1 policy is rolled out, taken over and retrained.
  "act_insertion_gn_dagger_takeover2|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER||--rounds 2 --episodes 40 --takeover 180:320 --eval-episodes 20"
  # One takeover round with a later window, 260..=330: the carry's end and the push, where the
  # takeover row's policies still fail (aligned 82-98%, inserted 50-82%); round 0 as above.
  "act_insertion_gn_dagger_takeover_late|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER||--rounds 1 --episodes 40 --takeover 260:330 --eval-episodes 20"
  # One takeover round of 80 (the first 40 are the takeover row's): whether more takeover parts
  # from round 0's policy help, as a second round from round 1's did not.
  "act_insertion_gn_dagger_takeover80|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER||--rounds 1 --episodes 80 --takeover 180:320 --eval-episodes 20"
  # Random 4-pixel shifts of every training image on the group-norm model of
  # act_insertion_gn_demos100 (the same demos, held-out episodes and steps), which it pairs with.
  "act_insertion_gn_shift4_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000 train.augment_shift=4"
  # The cube's 95% schedule on insertion (configs/act_insertion_gn.toml): warmup-cosine from 2e-4
  # instead of a constant 1e-4, the rest as act_insertion_gn_demos100 (the same demos, held-out
  # episodes and steps), which it pairs with.
  "act_insertion_gn_cos_demos100|ins_cam96_100|configs/act_insertion_gn.toml|50|$ENSEMBLED"
  # One takeover round of 40 (as act_insertion_gn_dagger_takeover) on that schedule; its round 0 is
  # the row above's run of the same seed.
  "act_insertion_gn_cos_dagger_takeover|ins_cam96_100|configs/act_insertion_gn.toml|50|$ENSEMBLED|dagger.render_quality=fast||--rounds 1 --episodes 40 --takeover 180:320 --eval-episodes 20|act_insertion_gn_cos_demos100"
  # The exportable twin (issue 32) of the insertion's round 0: ResNet18 with frozen batch norm in
  # place of act_insertion_gn_demos100's small group-norm trunk (the same demos, held-out episodes
  # and steps), its acting keys set in training as the takeover rows' round 0 has them.
  "act_insertion_r18_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone=resnet18 train.steps=10000 policy.n_action_steps=1 policy.temporal_ensemble_coeff=0.01"
  # An exponential moving average of the weights (train.ema_decay = 0.999, about the last 1000
  # steps) on act_insertion_gn_demos100 (the same demos, held-out episodes, steps and training
  # losses: the average leaves the training alone), which it pairs with; the average is what is
  # scored on the held-out frames, kept as best/ and evaluated. Its acting keys are set in training
  # so that the takeover row below can take its run as round 0.
  "act_insertion_gn_ema_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone_norm=group_norm train.steps=10000 train.ema_decay=0.999 policy.n_action_steps=1 policy.temporal_ensemble_coeff=0.01"
  # The exportable twin of the weight-average row above: ResNet18 with frozen batch norm in place
  # of the small group-norm trunk, the rest as act_insertion_gn_ema_demos100.
  "act_insertion_r18_ema_demos100|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone=resnet18 train.steps=10000 train.ema_decay=0.999 policy.n_action_steps=1 policy.temporal_ensemble_coeff=0.01"
  # One takeover round of 40 (as act_insertion_gn_dagger_takeover) with the weight average; its
  # round 0 is act_insertion_gn_ema_demos100's run of the same seed.
  "act_insertion_gn_ema_dagger_takeover|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER train.ema_decay=0.999||--rounds 1 --episodes 40 --takeover 180:320 --eval-episodes 20|act_insertion_gn_ema_demos100"
  # DART and DAgger both on the camera insertion: the winner above from act_insertion_gn_dart001's
  # DART demos (0.01 rad) instead of the clean ones; its round 0 trained by the DAgger job.
  "act_insertion_gn_ema_dart_dagger_takeover|ins_cam96_dart001|configs/act_insertion.toml|50|$ENSEMBLED|$GN_DAGGER train.ema_decay=0.999||--rounds 1 --episodes 40 --takeover 180:320 --eval-episodes 20"
  # The exportable twin of the insertion's winner (the row above): the same takeover round on
  # ResNet18 with frozen batch norm; its round 0 is act_insertion_r18_ema_demos100's run.
  "act_insertion_r18_ema_dagger_takeover|ins_cam96_100|configs/act_insertion.toml|50|$ENSEMBLED|policy.backbone=resnet18 train.steps=10000 train.ema_decay=0.999 policy.n_action_steps=1 policy.temporal_ensemble_coeff=0.01 dagger.render_quality=fast||--rounds 1 --episodes 40 --takeover 180:320 --eval-episodes 20|act_insertion_r18_ema_demos100"
)
QUICK_ROWS=(promp_transfer_cube dmp_transfer_cube bc_transfer_cube)

# dataset kind -> task and `mimic record` arguments
record_args() {
  case "$1" in
    tc_state) echo "--task transfer_cube --episodes 50 --no-images" ;;
    # DART (issue 32): the expert's executed actions perturbed, its clean actions recorded.
    tc_state_dart002) echo "--task transfer_cube --episodes 50 --no-images --noise 0.02" ;;
    tc_state_dart003) echo "--task transfer_cube --episodes 50 --no-images --noise 0.03" ;;
    tc_state_dart_replan002) echo "--task transfer_cube --episodes 50 --no-images --noise 0.02 --expert replanning" ;;
    ins_state) echo "--task insertion --episodes 50 --no-images" ;;
    ins_state100) echo "--task insertion --episodes 100 --no-images" ;;
    tc_cam96) echo "--task transfer_cube --episodes 50 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96) echo "--task insertion --episodes 50 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96_100) echo "--task insertion --episodes 100 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96_dart001) echo "--task insertion --episodes 120 --noise 0.01 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96_100_replan) echo "--task insertion --episodes 100 --expert replanning --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96_100_replan_dart0005) echo "--task insertion --episodes 100 --expert replanning --noise 0.005 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    ins_cam96_200) echo "--task insertion --episodes 200 --width 128 --height 96 --render-quality fast --workers $WORKERS" ;;
    particle_8d) echo "--task particle --dims 8 --episodes 500" ;;
    *) echo "reproduce: unknown dataset kind $1" >&2; exit 2 ;;
  esac
}
task_of() { case "$1" in tc_*) echo transfer_cube ;; ins_*) echo insertion ;; particle_*) echo particle ;; esac; }

row_field() {  # row-name field-index
  local r
  for r in "${ROWS[@]}"; do
    IFS='|' read -r -a f <<< "$r"
    if [ "${f[0]}" = "$1" ]; then echo "${f[$2]:-}"; return 0; fi
  done
  return 1
}

selected=()
quick=0
readme=()
for a in "$@"; do
  case "$a" in
    --quick) quick=1 ;;
    --readme) readme=(--readme README.md) ;;
    --list)
      for r in "${ROWS[@]}"; do IFS='|' read -r -a f <<< "$r"; printf '%-30s %-14s %s\n' "${f[0]}" "$(task_of "${f[1]}")" "${f[2]}"; done
      exit 0 ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    -*) echo "reproduce: unknown option $a (see --help)" >&2; exit 2 ;;
    *) row_field "$a" 0 >/dev/null || { echo "reproduce: unknown row $a (see --list)" >&2; exit 2; }
       selected+=("$a") ;;
  esac
done
if ((quick)); then
  SEEDS=${SEEDS_QUICK:-0}
  RESULTS_DEFAULT=$OUT/records
  ((${#selected[@]})) || selected=("${QUICK_ROWS[@]}")
fi
if ((${#selected[@]} == 0)); then
  for r in "${ROWS[@]}"; do selected+=("${r%%|*}"); done
fi

# An evaluation-only row trains (or finds) the other row's runs exactly as that row would: that row
# must exist, and the row's own dataset, config and training settings must be its (else `--list`
# would show what was not run). Checked for every row before any work starts.
for row in "${selected[@]}"; do
  trained_by=$(row_field "$row" 6)
  [ -n "$trained_by" ] || continue
  row_field "$trained_by" 0 >/dev/null || { echo "reproduce: row $row evaluates the runs of $trained_by, which is no row" >&2; exit 2; }
  for i in 1 2 5; do
    if [ "$(row_field "$row" $i)" != "$(row_field "$trained_by" $i)" ]; then
      echo "reproduce: row $row evaluates the runs of $trained_by but names another dataset, config or training settings ($(row_field "$row" $i) against $(row_field "$trained_by" $i))" >&2
      exit 2
    fi
  done
done

# Figures that are not the table's (fewer steps, other evaluation episodes) never become its records.
if [ -n "$STEPS" ] || [ "$EVAL_SEED" != 0 ]; then RESULTS_DEFAULT=$OUT/records; fi
RESULTS=${RESULTS:-$RESULTS_DEFAULT}
if [ -n "${MIMIC_BIN:-}" ]; then
  M=$MIMIC_BIN
else
  cargo build --locked -q --workspace --all-targets >&2
  M=${CARGO_TARGET_DIR:-target}/debug/mimic
fi
# The build that evaluates (and, unless a run was finished earlier, trains): each record names it.
MIMIC_VERSION=$("$M" --version 2>/dev/null || echo "mimic (version unknown)")
export MIMIC_VERSION
mkdir -p "$OUT/data" "$OUT/runs" "$OUT/evals"
log() { printf '\nreproduce [%s]: %s\n' "$(date +%H:%M:%S)" "$*" >&2; }

for row in "${selected[@]}"; do
  kind=$(row_field "$row" 1); config=$(row_field "$row" 2)
  episodes=$(row_field "$row" 3); extra=$(row_field "$row" 4); train_sets=$(row_field "$row" 5)
  trained_by=$(row_field "$row" 6); dagger_args=$(row_field "$row" 7); round0_row=$(row_field "$row" 8)
  task=$(task_of "$kind")
  for s in $SEEDS; do
    demo_seed=$((1000 * s))
    data="$OUT/data/${kind}_d${demo_seed}"
    if [ ! -d "$data" ]; then
      log "$row seed $s: recording $kind demos from seed $demo_seed -> $data"
      # shellcheck disable=SC2046
      "$M" record $(record_args "$kind") --seed "$demo_seed" --out "$data"
    fi
    id="${trained_by:-$row}_s${s}"
    run="$OUT/runs/$id"
    if [ ! -f "$run.done" ]; then
      sets=(--set "dataset.path=$data" --set "run.name=$id" --set "run.output_dir=$OUT/runs" --set "run.seed=$s")
      for kv in $train_sets; do sets+=(--set "$kv"); done
      if [ -n "$STEPS" ] && grep -q '^type = "\(bc\|ibc\|act\)"' "$config"; then sets+=(--set "train.steps=$STEPS"); fi
      start=$(date +%s.%N)
      if [ -n "$dagger_args" ]; then
        round0="$OUT/runs/${round0_row}_s${s}"
        if [ -n "$round0_row" ] && [ ! -d "$run/round_00" ] && [ -f "$round0.done" ]; then
          log "$row seed $s: round 0 is $round0, copied in"
          # A copy an earlier call left unfinished is started again (cp -r into an existing folder
          # would nest the run inside it).
          rm -rf "$run/round_00.tmp"
          mkdir -p "$run" && cp -r "$round0" "$run/round_00.tmp" && mv "$run/round_00.tmp" "$run/round_00"
        fi
        # A DAgger run goes on where it stopped by itself.
        log "$row seed $s: DAgger $config (seed $s, $dagger_args) -> $run"
        # shellcheck disable=SC2086
        "$M" dagger "$config" "${sets[@]}" $dagger_args
      elif [ -d "$run/checkpoints" ] && ls "$run/checkpoints" | grep -q '^step_'; then
        log "$row seed $s: resuming $run"
        "$M" train --resume "$run"
      else
        rm -rf "$run"
        log "$row seed $s: training $config (seed $s) -> $run"
        "$M" train "$config" "${sets[@]}"
      fi
      # Wall time of every invocation that trained this run, summed over resumes.
      python3 -c "import sys,time; print(time.time()-float(sys.argv[1]))" "$start" >> "$run.seconds"
      touch "$run.done"
    fi
    if [ -n "$dagger_args" ]; then
      # The evaluated run is the last round's; its time is the whole DAgger job's.
      last=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['rounds'][-1]['round'])" "$run/dagger.json")
      id="$id/$(printf 'round_%02d' "$last")"
      cp "$OUT/runs/${trained_by:-$row}_s${s}.seconds" "$OUT/runs/$id.seconds"
      run="$OUT/runs/$id"
    fi
    ev="$OUT/evals/${row}_s${s}.json"
    if [ ! -f "$ev" ]; then
      log "$row seed $s: evaluating $run on $episodes episodes (seed $EVAL_SEED)"
      # shellcheck disable=SC2086
      "$M" eval sim --task "$task" --episodes "$episodes" --seed "$EVAL_SEED" --workers "$WORKERS" \
        --checkpoint "$run" $extra --json > "$ev.tmp"
      echo "$extra" > "$OUT/evals/${row}_s${s}.args"
      # Which run was evaluated, for the table (a row's own run unless it names another row's).
      echo "$id" > "$OUT/evals/${row}_s${s}.run"
      mv "$ev.tmp" "$ev"
    fi
    if [ ! -f "$RESULTS/${row}_s${s}.json" ] || [ "$ev" -nt "$RESULTS/${row}_s${s}.json" ]; then
      python3 scripts/reproduce_table.py record "$OUT" "$row" "$s" "$RESULTS"
      log "$row seed $s: recorded $RESULTS/${row}_s${s}.json"
    fi
  done
done

all_rows=()
for r in "${ROWS[@]}"; do all_rows+=("${r%%|*}"); done
python3 scripts/reproduce_table.py table "${readme[@]}" "$RESULTS" "$OUT" "${all_rows[@]}"
