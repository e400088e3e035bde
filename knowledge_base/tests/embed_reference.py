"""Reference sentence vectors for tests/retrieval.rs: all-MiniLM-L6-v2 (int8 ONNX) run by
Python's onnxruntime, tokenised by Python's tokenizers, mean-pooled and L2-normalised.
Usage: embed_reference.py MODEL_DIR SENTENCE...  → JSON list of {"ids": [...], "vector": [...]}"""
import json
import os
import sys

import numpy as np
import onnxruntime as ort
from tokenizers import Tokenizer


def main() -> None:
    model_dir, sentences = sys.argv[1], sys.argv[2:]
    tok = Tokenizer.from_file(os.path.join(model_dir, "tokenizer.json"))
    tok.no_padding()
    tok.enable_truncation(max_length=256)
    sess = ort.InferenceSession(os.path.join(model_dir, "model.onnx"), providers=["CPUExecutionProvider"])
    out = []
    for s in sentences:
        enc = tok.encode(s)
        ids = np.array([enc.ids], dtype=np.int64)
        mask = np.ones_like(ids)
        hidden = sess.run(["last_hidden_state"], {"input_ids": ids, "attention_mask": mask, "token_type_ids": np.zeros_like(ids)})[0]
        v = (hidden[0] * mask[0][:, None]).sum(axis=0) / mask.sum()
        v = v / max(np.linalg.norm(v), 1e-12)
        out.append({"ids": enc.ids, "vector": [float(x) for x in v]})
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
