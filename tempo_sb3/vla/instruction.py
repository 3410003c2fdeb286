"""A task-recognition bottleneck on the instruction: what the backbone reads of a sentence embedding.

Without it, the state backbone maps the frozen sentence embedding linearly into its FiLM parameters and its language
token. Trained on a dozen paraphrases per task, those maps are free wherever no training sentence lies, and a
reworded instruction (CALVIN's held-out wording sits at cosine ≈ 0.9 from its task's paraphrases) lands there: the
policy acts on a task it was never shown. A linear classifier on the same embeddings, trained on the same
paraphrases, recognises most held-out sentences (docs/results.md, "Held-out wording").

``InstructionBottleneck`` puts that classifier in the pathway: ``p = softmax(W e + b)`` over the training tasks,
and the backbone reads ``p @ P``, a mixture of one learned prototype per task, in place of ``e``. A reworded
sentence the classifier recognises gives (nearly) the same input as the training wording. Everything stays
differentiable: the imitation loss trains W and P through the policy, and SFT's ``task_loss`` adds the classifier's
cross-entropy against the sample's task (``logits``). ``set_prototypes`` starts P at each task's mean training
embedding and W at the nearest-mean classifier on them, so a policy trained without the bottleneck and given one
(SFT's ``init_from``) reads, at first, roughly what it read before.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch as th
from torch import nn

# the nearest-mean classifier's logit scale at initialisation: cosine similarities (within [-1, 1]) times this; a
# task's paraphrases sit about 0.2-0.4 closer (in cosine) to their own mean than to others', so 20 makes p peaked
PROTOTYPE_LOGIT_SCALE = 20.0


def check_classes(classes) -> tuple[str, ...]:
    if isinstance(classes, str) or not isinstance(classes, Sequence) or not classes \
            or not all(isinstance(c, str) and c for c in classes):
        raise ValueError(f"instruction_classes must be a non-empty list of task names, got {classes!r}")
    if len(set(classes)) != len(classes):
        raise ValueError(f"instruction_classes names a task twice: {list(classes)}")
    return tuple(classes)


class InstructionBottleneck(nn.Module):
    """(B, lang_dim) embeddings -> (B, lang_dim) mixtures of per-task prototypes (module docstring)."""

    def __init__(self, lang_dim: int, classes: Sequence[str]):
        super().__init__()
        self.classes = check_classes(classes)
        self.classifier = nn.Linear(lang_dim, len(self.classes))
        self.prototypes = nn.Parameter(th.zeros(len(self.classes), lang_dim))
        nn.init.normal_(self.prototypes, std=lang_dim ** -0.5)

    def logits(self, lang: th.Tensor) -> th.Tensor:
        return self.classifier(lang)

    def forward(self, lang: th.Tensor) -> th.Tensor:
        return th.softmax(self.logits(lang), dim=-1) @ self.prototypes

    def class_index(self, task_names: Sequence[str]) -> np.ndarray:
        """The class of each name in ``task_names``; a clear error for a task the bottleneck does not know."""
        unknown = sorted(set(task_names) - set(self.classes))
        if unknown:
            raise ValueError(f"tasks {unknown} are not among the policy's instruction_classes {list(self.classes)}")
        return np.array([self.classes.index(t) for t in task_names], np.int64)

    @th.no_grad()
    def set_prototypes(self, embeddings: dict[str, np.ndarray]) -> None:
        """Start at the nearest-mean classifier: ``embeddings`` maps a task to its training embeddings (n, lang_dim);
        tasks it does not name keep their random start."""
        for name, rows in embeddings.items():
            k = self.classes.index(name)
            mean = th.as_tensor(np.asarray(rows, np.float32)).mean(0)
            self.prototypes[k] = mean
            self.classifier.weight[k] = PROTOTYPE_LOGIT_SCALE * mean / mean.norm().clamp_min(1e-6)
            self.classifier.bias[k] = 0.0
