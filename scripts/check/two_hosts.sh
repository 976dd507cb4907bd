#!/usr/bin/env bash
# A 2-host MPI job on one machine: two network namespaces joined by a veth pair (addresses on
# that link only), OpenMPI launching one rank into each through a launcher that enters the
# namespace, its byte transfer layer held to TCP on that link. Trains a BC policy a few steps
# and evaluates a few episodes across the two "hosts", then checks both against one process.
#   scripts/check/two_hosts.sh [STEPS EPISODES]   (default 60 6; needs root and iproute2)
# Prints PASS and exits 0 when the 2-host loss curve is within 1e-5 of the 1-process curve and
# the per-episode results are identical. The namespaces and the veth pair are removed on exit.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
steps="${1:-60}" episodes="${2:-6}"
bin="$(realpath "${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}")"
[ -x "$bin" ] || { echo "two_hosts: no mimic binary at $bin (cargo build first, or set MIMIC_BIN)" >&2; exit 1; }
command -v ip >/dev/null || { echo "two_hosts: needs iproute2 (apt-get install iproute2)" >&2; exit 1; }

tag="mimic$$"
a="${tag}a" b="${tag}b"
net="10.231.$(( $$ % 200 + 20 ))"
work="$(mktemp -d "${TMPDIR:-/tmp}/mimic-two-hosts.XXXXXX")"
cleanup() {
  ip netns del "$a" 2>/dev/null || true
  ip netns del "$b" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

ip netns add "$a"
ip netns add "$b"
ip link add "v$a" type veth peer name "v$b"
ip link set "v$a" netns "$a"
ip link set "v$b" netns "$b"
ip -n "$a" addr add "$net.1/24" dev "v$a"
ip -n "$b" addr add "$net.2/24" dev "v$b"
for ns in "$a" "$b"; do
  ip -n "$ns" link set lo up
done
ip -n "$a" link set "v$a" up
ip -n "$b" link set "v$b" up

# OpenMPI's rsh launcher runs `AGENT HOST COMMAND...` to start its daemon on HOST: enter that
# host's namespace and run the command with a shell, as ssh would.
cat > "$work/netns-rsh" <<EOF
#!/bin/sh
host="\$1"; shift
case "\$host" in
  $net.1) ns=$a ;;
  $net.2) ns=$b ;;
  *) echo "netns-rsh: unknown host \$host" >&2; exit 1 ;;
esac
exec ip netns exec "\$ns" /bin/sh -c "\$*"
EOF
chmod +x "$work/netns-rsh"
printf '%s slots=1\n%s slots=1\n' "$net.1" "$net.2" > "$work/hosts"

export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
# mpirun itself runs on "host" a; every byte between the ranks goes over TCP on the veth link.
mpi=(ip netns exec "$a" mpirun -n 2 --hostfile "$work/hosts" --map-by node
     --mca plm_rsh_agent "$work/netns-rsh" --mca plm_rsh_no_tree_spawn 1
     --mca btl tcp,self --mca btl_tcp_if_include "$net.0/24" --mca oob_tcp_if_include "$net.0/24"
     -x PATH)

"$bin" record --task particle --dims 2 --episodes 12 --out "$work/particle" >/dev/null
cat > "$work/bc.toml" <<EOF
[run]
name = "bc"
output_dir = "$work/runs"
[dataset]
path = "$work/particle"
held_out_episodes = [10, 11]
[policy]
type = "bc"
hidden = [32, 32]
dropout = 0.1
[train]
steps = $steps
batch_size = 8
log_every = 1
checkpoint_every = $steps
eval_every = $steps
EOF

echo "two_hosts: ranks on $net.1 (namespace $a) and $net.2 (namespace $b)"
"${mpi[@]}" hostname -I
"${mpi[@]}" "$bin" train "$work/bc.toml" --set run.name=two_hosts
"$bin" train "$work/bc.toml" --set run.name=one >/dev/null 2>&1
ev=(eval sim --task particle --dims 2 --episodes "$episodes" --checkpoint "$work/runs/one" --json)
"${mpi[@]}" "$bin" "${ev[@]}" > "$work/eval_two_hosts.json"
"$bin" "${ev[@]}" > "$work/eval_one.json" 2>/dev/null

python3 - "$work" <<'PY'
import json, sys
w = sys.argv[1]
def losses(run):
    return [(r["step"], r["loss"]) for r in map(json.loads, open(f"{w}/runs/{run}/metrics.jsonl")) if "loss" in r]
a, b = losses("one"), losses("two_hosts")
assert [s for s, _ in a] == [s for s, _ in b], "the same steps"
gap = max(abs(x - y) / max(abs(x), 1e-12) for (_, x), (_, y) in zip(a, b))
e1, e2 = (json.load(open(f"{w}/eval_{n}.json")) for n in ("one", "two_hosts"))
same = e1["per_episode"] == e2["per_episode"]
print(f"two_hosts: {len(a)} training steps, largest relative loss gap {gap:.2e}; "
      f"{e2['episodes']} episodes, per-episode results {'identical' if same else 'DIFFERENT'}")
ok = gap < 1e-5 and same
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
PY
