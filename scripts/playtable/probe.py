"""Do the frozen encoder features locate the blocks? Linear and MLP probes from φ to block x, y (privileged state used only as the probe target).

Output: results/playtable/analysis/probe.txt."""

import numpy as np
import torch
from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
from dynaguide.experiments.playtable import pipeline as P
from dynaguide.data import EpisodeReader, WindowIndex
from dynaguide.envs.playtable.behaviours import STATE_SLICES

cfg = PlayTablePipelineConfig(root="runs/playtable")
enc = P.load_encoder(cfg)
tok = P.frame_tokens(cfg, enc, "train.hdf5", progress=False).flatten(1).numpy()
w = WindowIndex(EpisodeReader(cfg.path("train.hdf5")), ["state"], 1, 1)
st = w.load()["state"]
y = np.concatenate([st[:, STATE_SLICES[f"block_{c}"]][:, :2] for c in ("red", "blue", "pink")], 1)
rng = np.random.default_rng(0)
idx = rng.permutation(len(tok))
tr, te = idx[:30000], idx[30000:36000]
X = np.concatenate([tok, np.ones((len(tok), 1))], 1)
for lam in [1.0, 10.0]:
    A = X[tr].T @ X[tr] + lam * np.eye(X.shape[1])
    W = np.linalg.solve(A, X[tr].T @ y[tr])
    err = np.abs(X[te] @ W - y[te])
    print("linear probe lam", lam, "block xy abs err (cm) mean", (err.mean(0) * 100).round(2))
# nonlinear: small MLP
Xt = torch.tensor(tok[tr])
yt = torch.tensor(y[tr], dtype=torch.float32)
Xe = torch.tensor(tok[te])
ye = torch.tensor(y[te], dtype=torch.float32)
mu, sd = Xt.mean(0), Xt.std(0) + 1e-3
m = torch.nn.Sequential(torch.nn.Linear(512, 256), torch.nn.ReLU(), torch.nn.Linear(256, 6))
opt = torch.optim.Adam(m.parameters(), 1e-3)
for _i in range(1500):
    b = torch.randint(0, len(Xt), (256,))
    l = (m((Xt[b] - mu) / sd) - yt[b]).pow(2).mean()
    opt.zero_grad()
    l.backward()
    opt.step()
with torch.no_grad():
    print("MLP probe block xy abs err (cm)", ((m((Xe - mu) / sd) - ye).abs().mean(0) * 100).numpy().round(2))
