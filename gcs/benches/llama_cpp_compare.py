#!/usr/bin/env python3
"""The local LLM backends side by side, in one run, on the same GGUF file (issue 16).

speed: the in-process candle backend (`cargo bench -p cairn-gcs --bench local_llm`: prefill
       and decode tokens/s, seconds per clue) against llama.cpp (llama-cpp-python's
       OpenAI-compatible server on a loopback port, driven by `cairn-gcs assess --reasoner
       openai:URL` on the bench's three clues, with the bench's pipeline settings: BM25,
       two guidance entries per stage). llama.cpp's tokens/s are its own timings
       (`llama_perf_context_print` in the server's log, one per request).
micro: llama.cpp in-process (llama-cpp-python), 1 and 2 threads, on fixed token counts (the
       bench's prompt and answer sizes): prefill, free decoding, decoding under a JSON grammar.
eval:  `cairn-gcs eval` on the first case of each profile (11 cases) for the models named,
       each through llama.cpp's server, and SmolLM2 in-process with --candle.

Run from the repository root after `. .ci/setup` with the opt-in parts of
.ci/setup.d/llama.sh (`CAIRN_LLAMA=1 CAIRN_GEMMA3=1 . .ci/setup`):
    python3 gcs/benches/llama_cpp_compare.py speed
    python3 gcs/benches/llama_cpp_compare.py micro [--prompt 700 --decode 70 --reps 3]
    python3 gcs/benches/llama_cpp_compare.py eval [--candle] [--gemma3] [--smollm2] [--threads 1]
The bench profile is used throughout (outputs in target/release).
"""

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
BIN = os.path.join(ROOT, "target", "release", "cairn-gcs")
BRIEFING = os.path.join(ROOT, "gcs", "examples", "lost_girl", "briefing.json")
# As in gcs/benches/local_llm.rs: (library clue, location type, C_cv).
CLUES = [("red_hat_in_water", "water", 0.35), ("doll", "near_lkp", 0.9),
         ("red_cloth_in_tree", "tree", 0.35)]
THREADS = 2
PERF = re.compile(r"(prompt eval|eval) time =\s*([\d.]+) ms /\s*(\d+) (tokens|runs)")


def env_path(name, why):
    v = os.environ.get(name)
    if not v or not os.path.exists(v):
        sys.exit(f"${name} is not set or not a file ({why}); run `. .ci/setup` "
                 "(CAIRN_LLAMA=1 CAIRN_GEMMA3=1 for the opt-in parts)")
    return v


def build():
    if os.environ.get("CAIRN_COMPARE_NO_BUILD") == "1":  # target/release/cairn-gcs as it is
        return
    subprocess.run(["cargo", "build", "--profile", "bench", "-p", "cairn-gcs", "--bin",
                    "cairn-gcs"], cwd=ROOT, check=True)


class Server:
    """llama-cpp-python's server on a free loopback port; its log kept for the timings."""

    def __init__(self, gguf, extra=(), threads=2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
        py = env_path("CAIRN_LLAMA_PYTHON", "llama-cpp-python[server]")
        cmd = [py, "-m", "llama_cpp.server", "--model", gguf, "--host", "127.0.0.1",
               "--port", str(self.port), "--n_ctx", "4096", "--n_threads", str(threads),
               "--n_threads_batch", str(threads), "--verbose", "True", *extra]
        t = time.monotonic()
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT)
        while True:
            if self.proc.poll() is not None:
                self.log.seek(0)
                sys.exit(f"llama server exited:\n{self.log.read()[-3000:]}")
            try:
                urllib.request.urlopen(self.url + "/v1/models", timeout=2).read()
                break
            except OSError:
                if time.monotonic() - t > 180:
                    sys.exit("llama server not up after 180 s")
                time.sleep(0.5)
        self.load_s = time.monotonic() - t

    def mark(self):
        self.log.flush()
        return os.path.getsize(self.log.name)

    def perf_since(self, offset):
        """(prompt tokens, prompt ms, decoded tokens, decode ms, requests) logged after offset."""
        with open(self.log.name, encoding="utf-8", errors="replace") as f:
            f.seek(offset)
            text = f.read()
        p_tok = p_ms = d_tok = d_ms = n = 0
        for kind, ms, count, _ in PERF.findall(text):
            if kind == "prompt eval":
                p_tok += int(count)
                p_ms += float(ms)
                n += 1
            else:
                d_tok += int(count)
                d_ms += float(ms)
        return p_tok, p_ms, d_tok, d_ms, n

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def config(tmp, model_name="local", name="gcs.toml"):
    path = os.path.join(tmp, name)
    with open(path, "w") as f:
        f.write(f"""[pipeline]
retrieval_k = 2

[pipeline.retriever]
dense = false

[openai]
model = "{model_name}"
api_key_env = "CAIRN_NO_KEY"
timeout_ms = 300000
max_retries = 0
max_concurrency = 1
max_tokens = 256
""")
    return path


def candle_bench():
    t = time.monotonic()
    out = subprocess.run(["cargo", "bench", "-p", "cairn-gcs", "--bench", "local_llm"],
                         cwd=ROOT, check=True, capture_output=True, text=True).stdout
    wall = time.monotonic() - t
    print(out)
    pre = re.search(r"prefill: (\d+) tokens/s \((\d+) tokens\)", out)
    dec = re.search(r"grammar: ([\d.]+) tokens/s \((\d+) tokens\)", out)
    clues = [float(m) for m in re.findall(r"CLUE TOTAL\s+([\d.]+)", out)]
    calls = [int(m) for m in re.findall(r"(\d+) model calls", out)]
    return {"prefill": float(pre.group(1)), "prefill_tokens": int(pre.group(2)),
            "decode": float(dec.group(1)), "decode_tokens": int(dec.group(2)),
            "clues": clues, "calls": calls, "wall": wall}


def assess(cfg, clue, reasoner):
    t = time.monotonic()
    out = subprocess.run([BIN, "--config", cfg, "assess", "--briefing", BRIEFING, "--clue",
                          clue, "--reasoner", reasoner], check=True, capture_output=True,
                         text=True).stdout
    return time.monotonic() - t, json.loads(out)


def clue_files(tmp):
    files = []
    for cid, loc, c_cv in CLUES:
        out = subprocess.run([BIN, "clue", "--briefing", BRIEFING, "--library-clue", cid,
                              "--location", loc, "--c-cv", str(c_cv)], check=True,
                             capture_output=True, text=True).stdout
        path = os.path.join(tmp, cid + ".json")
        with open(path, "w") as f:
            f.write(out)
        files.append((cid, path))
    return files


def speed(args):
    gguf = env_path("CAIRN_SMOLLM2_GGUF", "SmolLM2 GGUF from .ci/setup.d/llm.sh")
    build()
    ours = None if args.skip_candle else candle_bench()
    tmp = tempfile.mkdtemp()
    cfg = config(tmp, "smollm2")
    clues = clue_files(tmp)
    base = [assess(cfg, path, "deterministic")[0] for _, path in clues]
    srv = Server(gguf, threads=args.threads)
    print(f"llama server up in {srv.load_s:.1f} s at {srv.url}")
    rows, tot = [], [0, 0.0, 0, 0.0, 0]
    try:
        for cid, path in clues:
            mark = srv.mark()
            secs, v = assess(cfg, path, "openai:" + srv.url)
            time.sleep(0.2)
            perf = srv.perf_since(mark)
            tot = [a + b for a, b in zip(tot, perf)]
            a = v["assessment"]
            failed = sum(1 for s in a["stages"] for at in s["attempts"]
                         if at["outcome"]["outcome"] == "failed")
            rows.append((cid, secs, a["counts"], perf, failed, a["decision"]["kind"]))
    finally:
        srv.stop()
    print(f"\n{'clue':<18} {'s':>6} {'calls':>5} {'fallb':>5} {'failed':>6} {'prompt':>6} "
          f"{'pre t/s':>8} {'decoded':>7} {'dec t/s':>8} decision")
    for cid, secs, c, (pt, pms, dt, dms, n), failed, kind in rows:
        print(f"{cid:<18} {secs:>6.2f} {c['model_calls']:>5} {c['fallbacks']:>5} {failed:>6} "
              f"{pt:>6} {pt / max(pms, 1e-9) * 1e3:>8.0f} {dt:>7} "
              f"{dt / max(dms, 1e-9) * 1e3:>8.1f} {kind}")
    l_pre = tot[0] / max(tot[1], 1e-9) * 1e3
    l_dec = tot[2] / max(tot[3], 1e-9) * 1e3
    l_clue = [r[1] for r in rows]
    print(f"\nCLI overhead per clue (deterministic reasoner, same command): "
          f"{statistics.mean(base):.2f} s")
    print(f"\nSmolLM2-135M-Instruct Q4_1, candle 2 threads, llama.cpp {args.threads}, "
          f"same machine, one run (load average {os.getloadavg()[0]:.1f}):")
    print(f"| | candle (in-process) | llama.cpp (llama-cpp-python server) | candle slower by |")
    print("|---|---|---|---|")
    if ours:
        print(f"| prefill, tokens/s | {ours['prefill']:.0f} | {l_pre:.0f} | "
              f"{l_pre / ours['prefill']:.1f}x |")
        print(f"| decode, tokens/s | {ours['decode']:.1f} | {l_dec:.1f} | "
              f"{l_dec / ours['decode']:.1f}x |")
        print(f"| per clue, s (mean; min-max) | {statistics.mean(ours['clues']):.1f}; "
              f"{min(ours['clues']):.1f}-{max(ours['clues']):.1f} | "
              f"{statistics.mean(l_clue):.1f}; {min(l_clue):.1f}-{max(l_clue):.1f} | "
              f"{statistics.mean(ours['clues']) / statistics.mean(l_clue):.1f}x |")
        print(f"| tokens prefilled / decoded, 3 clues | {ours['prefill_tokens']} / "
              f"{ours['decode_tokens']} | {tot[0]} / {tot[2]} | |")
    else:
        print(f"| prefill, tokens/s | - | {l_pre:.0f} | |")
        print(f"| decode, tokens/s | - | {l_dec:.1f} | |")
        print(f"| per clue, s | - | {statistics.mean(l_clue):.1f} | |")


MICRO = r"""
import json, statistics, sys, time
import llama_cpp
from llama_cpp.llama_grammar import LlamaGrammar
gguf, threads, prompt_tokens, decode_tokens, reps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
llm = llama_cpp.Llama(model_path=gguf, n_ctx=4096, n_threads=threads, n_threads_batch=threads, verbose=False)
text = open(sys.argv[6]).read()
toks = llm.tokenize(text.encode())[:prompt_tokens]
schema = json.dumps({"type": "object", "properties": {
    "relevance": {"enum": ["high", "medium", "low"]}, "rationale": {"type": "string"}},
    "required": ["relevance", "rationale"]})
out = {}
for label in ("free", "grammar"):
    pre, dec = [], []
    for _ in range(reps):
        g = LlamaGrammar.from_json_schema(schema, verbose=False) if label == "grammar" else None
        llm.reset()
        t = time.perf_counter(); llm.eval(toks); pre.append(len(toks) / (time.perf_counter() - t))
        n, t = 0, time.perf_counter()
        for tok in llm.generate(toks, temp=0.0, grammar=g):
            n += 1
            if n >= decode_tokens or tok == llm.token_eos():
                break
        dec.append(n / (time.perf_counter() - t))
    out[label] = (statistics.median(pre), statistics.median(dec), n)
print(json.dumps(out))
"""


def micro(args):
    """llama.cpp in-process on fixed token counts (the candle bench's per-call sizes)."""
    gguf = env_path("CAIRN_SMOLLM2_GGUF", "SmolLM2 GGUF from .ci/setup.d/llm.sh")
    py = env_path("CAIRN_LLAMA_PYTHON", "llama-cpp-python")
    text = os.path.join(ROOT, "README.md")
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(MICRO)
    print(f"llama-cpp-python in-process, prompt {args.prompt} tokens (README text), "
          f"decode up to {args.decode} tokens greedy, median of {args.reps}")
    print("| threads | prefill tok/s | decode tok/s (free) | decode tok/s (JSON grammar) |")
    print("|---|---|---|---|")
    for threads in (1, 2):
        out = subprocess.run([py, f.name, gguf, str(threads), str(args.prompt),
                              str(args.decode), str(args.reps), text], check=True,
                             capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(f"| {threads} | {r['free'][0]:.0f} | {r['free'][1]:.1f} | "
              f"{r['grammar'][1]:.1f} ({r['grammar'][2]} tokens) |")


def cases():
    """The first [[case]] of each profile file of knowledge_base/eval/: (name, file text)."""
    src = os.path.join(ROOT, "knowledge_base", "eval")
    out = []
    for name in sorted(os.listdir(src)):
        if name.endswith(".toml"):
            with open(os.path.join(src, name)) as f:
                parts = f.read().split("[[case]]")
            out.append((name, parts[0] + "[[case]]" + parts[1]))
    return out


def eval_model(label, reasoner, cfg, tmp, results, lock):
    """`cairn-gcs eval` one case at a time (a loaded box may not finish all): prints each."""
    for i, (name, text) in enumerate(cases()):
        d = os.path.join(tmp, f"{abs(hash(label))}-{i}")
        os.makedirs(d)
        with open(os.path.join(d, name), "w") as f:
            f.write(text)
        t = time.monotonic()
        r = subprocess.run([BIN, "--config", cfg, "eval", d, "--reasoner", reasoner],
                           capture_output=True, text=True)
        secs = time.monotonic() - t
        agree = re.search(r"\*\*(\d+)/(\d+)", r.stdout)
        wrong = re.search(r"expected (\w+)/(\w+), got (\w+)/(\w+)", r.stdout)
        got = f"{wrong.group(3)}/{wrong.group(4)}" if wrong else "as expected"
        row = (label, name[:-5], bool(agree and agree.group(1) == "1"), got, secs)
        with lock:
            results.append(row)
            print(f"{label}: {row[1]}: {'agree' if row[2] else 'disagree'} ({got}), "
                  f"{secs:.0f} s", flush=True)
            if r.returncode not in (0, 1):
                print(r.stderr[-1500:], flush=True)


def evaluate(args):
    """The models at once, each through its own server (one thread each by default)."""
    import threading
    build()
    tmp = tempfile.mkdtemp()
    runs = []
    if args.smollm2:
        runs.append(("SmolLM2-135M-Instruct Q4_1, llama.cpp",
                     env_path("CAIRN_SMOLLM2_GGUF", "SmolLM2"), ()))
    if args.gemma3:
        # The GGUF carries no chat template: llama-cpp-python's Gemma turns (it drops the
        # system turn; the stage prompt holds the rules and the schema anyway).
        runs.append(("Gemma 3 270M Q4_K_M, llama.cpp", env_path("CAIRN_GEMMA3_GGUF", "Gemma 3"),
                     ("--chat_format", "gemma")))
    jobs, servers = [], []
    for i, (label, gguf, extra) in enumerate(runs):
        srv = Server(gguf, extra, threads=args.threads)
        servers.append(srv)
        jobs.append((label, "openai:" + srv.url, config(tmp, "local", name=f"eval{i}.toml")))
    if args.candle:
        jobs.append(("SmolLM2-135M-Instruct Q4_1, candle in-process",
                     "local:" + env_path("CAIRN_SMOLLM2_GGUF", "SmolLM2"),
                     config(tmp, "local", name="candle.toml")))
    results, lock = [], threading.Lock()
    threads = [threading.Thread(target=eval_model, args=(*j, tmp, results, lock)) for j in jobs]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for srv in servers:
            srv.stop()
    print("\nFirst case of each profile, BM25, two guidance entries per stage:")
    print("| model (route) | cases | agree | seconds per case |\n|---|---|---|---|")
    for label, *_ in jobs:
        rows = [r for r in results if r[0] == label]
        print(f"| {label} | {len(rows)} | {sum(r[2] for r in rows)} | "
              f"{statistics.mean(r[4] for r in rows) if rows else 0:.0f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--skip-candle", action="store_true", help="llama.cpp only")
    s.add_argument("--threads", type=int, default=THREADS, help="llama.cpp threads")
    m = sub.add_parser("micro")
    m.add_argument("--prompt", type=int, default=700)
    m.add_argument("--decode", type=int, default=70)
    m.add_argument("--reps", type=int, default=3)
    e = sub.add_parser("eval")
    e.add_argument("--candle", action="store_true", help="also SmolLM2 in-process (slow)")
    e.add_argument("--smollm2", action="store_true", help="SmolLM2 through llama.cpp")
    e.add_argument("--gemma3", action="store_true", help="Gemma 3 270M through llama.cpp")
    e.add_argument("--threads", type=int, default=1, help="per server")
    args = ap.parse_args()
    {"speed": speed, "micro": micro, "eval": evaluate}[args.cmd](args)


if __name__ == "__main__":
    main()
