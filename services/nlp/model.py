"""The phrase classifier of the paper and its two baselines, in torch.

Att-Bi-LSTM (the paper's Fig.): embedding -> bi-directional LSTM whose forward and backward states
are added, h_i = h→_i + h←_i -> location-based attention α_i = wᵀ tanh(h_i), softmax over the phrase,
r = Σ α_i h_i, h* = tanh(r) -> dense layer with 3 outputs -> softmax.
Baselines: a plain LSTM (last state) and a Bi-LSTM (last forward + first backward state), with the
same embedding and output layers.

Embedding layer: e_i = W_p v_i, where v_i is the word's all-MiniLM-L6-v2 vector (frozen, like the
paper's Word2Vec vectors) and W_p is learned. Words never seen in training still get a meaningful
vector, so "scoot over to the canteen" lands near "go to the restaurant".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.nlp.embed import DIM, Embedder
from services.nlp.text import words

LABELS = ["goal", "constraint", "uninformative"]
KINDS = ["lstm", "bilstm", "att-bilstm"]


@dataclass
class ClassifierConfig:
    kind: str = "att-bilstm"
    embed_dim: int = 64  # p_e: size of e_i
    hidden: int = 64  # p: size of h_i
    max_words: int = 32  # phrases are capped at this many words
    dropout: float = 0.3  # on e_i and on h*: the data is small, and unseen wordings are the norm


class PhraseClassifier(nn.Module):
    def __init__(self, cfg: ClassifierConfig):
        super().__init__()
        if cfg.kind not in KINDS:
            raise ValueError(f"kind {cfg.kind!r}: one of {KINDS}")
        self.cfg = cfg
        self.project = nn.Linear(DIM, cfg.embed_dim)
        bidirectional = cfg.kind != "lstm"
        self.lstm = nn.LSTM(cfg.embed_dim, cfg.hidden, batch_first=True, bidirectional=bidirectional)
        self.w = nn.Parameter(torch.randn(cfg.hidden) * 0.1) if cfg.kind == "att-bilstm" else None
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(cfg.hidden, len(LABELS))

    def forward(self, vectors: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """vectors (B, T, 384) word vectors, lengths (B,) -> (logits (B, 3), attention (B, T) or None)."""
        e = self.drop(self.project(vectors))
        packed = nn.utils.rnn.pack_padded_sequence(e, lengths.cpu(), batch_first=True, enforce_sorted=False)
        out, (h_n, _) = self.lstm(packed)
        p = self.cfg.hidden
        if self.cfg.kind == "lstm":
            return self.out(self.drop(torch.tanh(h_n[-1]))), None
        if self.cfg.kind == "bilstm":
            return self.out(self.drop(torch.tanh(h_n[0] + h_n[1]))), None  # last forward + last backward (first word)
        out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=vectors.shape[1])
        h = out[..., :p] + out[..., p:]  # h_i = h→_i + h←_i
        scores = torch.tanh(h) @ self.w  # α_i = wᵀ tanh(h_i)
        mask = torch.arange(vectors.shape[1], device=vectors.device)[None, :] < lengths[:, None]
        alpha = torch.softmax(scores.masked_fill(~mask, float("-inf")), dim=1)
        r = (alpha[..., None] * h).sum(dim=1)  # r = Σ α_i h_i
        return self.out(self.drop(torch.tanh(r))), alpha  # h* = tanh(r)


def phrase_tensors(phrases: list[str], embedder: Embedder, max_words: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad a batch of phrases into (B, T, 384) word vectors and (B,) lengths. An empty phrase is one
    padding word, so every row has length >= 1."""
    toks = [words(p)[:max_words] or [""] for p in phrases]
    vocab = sorted({w for t in toks for w in t})
    table = dict(zip(vocab, embedder.encode(vocab)))
    T = max(len(t) for t in toks)
    x = np.zeros((len(toks), T, DIM), np.float32)
    for i, t in enumerate(toks):
        x[i, :len(t)] = [table[w] for w in t]
    return torch.from_numpy(x), torch.tensor([len(t) for t in toks])


class Classifier:
    """A trained PhraseClassifier with its embedder: phrases in, labels and probabilities out."""

    def __init__(self, net: PhraseClassifier, embedder: Embedder):
        self.net, self.embedder = net.eval(), embedder

    @torch.no_grad()
    def predict(self, phrases: list[str]) -> list[tuple[str, dict[str, float], list[float] | None]]:
        """For each phrase: (label, {label: probability}, attention weights per word or None)."""
        if not phrases:
            return []
        x, lengths = phrase_tensors(phrases, self.embedder, self.net.cfg.max_words)
        logits, alpha = self.net(x, lengths)
        probs = torch.softmax(logits, dim=1).numpy()
        out = []
        for i, p in enumerate(probs):
            att = alpha[i, :lengths[i]].tolist() if alpha is not None else None
            out.append((LABELS[int(p.argmax())], {lab: float(v) for lab, v in zip(LABELS, p)}, att))
        return out


def save(net: PhraseClassifier, path: str | Path, metrics: dict | None = None) -> None:
    torch.save({"config": asdict(net.cfg), "state": net.state_dict(), "labels": LABELS,
                "metrics": metrics or {}}, path)


def load(path: str | Path, embedder: Embedder) -> Classifier:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if blob.get("labels") != LABELS:
        raise ValueError(f"{path}: labels {blob.get('labels')} do not match {LABELS}")
    net = PhraseClassifier(ClassifierConfig(**blob["config"]))
    net.load_state_dict(blob["state"])
    return Classifier(net, embedder)
