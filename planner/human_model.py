"""The complete human model of Sec. 6.2-6.3 for any domain: the interim AMM in every communication
context, with the domain's compliance acting on her subgoal dynamics, the response model, and the
exact belief update over x_H (`ContextHumanModel`).

A communication context acts on the joint P(a, x' | x, f) = pi_H T_X of the interim model: the
domain's compliance q_c replaces the subgoal marginal P(x' | x, f) and keeps P(a | x, f, x'), so
an obeyed command also moves her toward the commanded subgoal (Sec. 6.2: the indirect
influence). Feature f = interim feature * n_contexts + context; every query is an array lookup
over a batch. This is the robot's *belief* about people; it never reads a simulated person.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from planner.amm import AMM, normalize, t_px
from planner.communication import utterance_slot


class ContextHumanModel(ABC):
    """pi_H and T_X for every (s_F, communication context), the response model, and the belief
    update. A domain's subclass sets

    * `n_latent` (|X_H|), `n_messages` (|A_RC|) and `ask` (the message that asks her subgoal);
    * `n_contexts` and `_compliance(marg, c)`: q_c's subgoal marginal (F0, X, X') in context c,
      or None where the context is silence (the interim model itself);
    * `_contexts_of(comm_model)`: the context of every s_RC.

    `features` is the domain's interim feature map (`n_features`, `of_task_state`); `params` its
    `HumanModelParams` (the response model reads p_a, p_r, p_t)."""

    n_latent: int
    n_messages: int
    ask: int
    n_contexts: int

    def __init__(self, interim: AMM, features, comm_model, params):
        if interim.n_features != features.n_features:
            kind = getattr(features, "kind", None)
            named = f"the {kind!r} map" if kind else "the map"
            raise ValueError(
                f"interim model has {interim.n_features} features, {named} has "
                f"{features.n_features}"
            )
        self.interim, self.feature_map, self.comm_model, self.params = (
            interim,
            features,
            comm_model,
            params,
        )
        F0, X, A = interim.pi_H.shape
        self.n_features = F0 * self.n_contexts
        self.b_x0 = interim.b_x.copy()
        J = interim.pi_H[..., None] * interim.T_X  # (F0, X, A, X')
        marg = J.sum(2)  # (F0, X, X')
        act_given = np.where(
            marg[:, :, None, :] > 0,
            J / np.where(marg > 0, marg, 1)[:, :, None, :],
            interim.pi_H[..., None],
        )  # P(a | x, f, x')
        pi = np.empty((F0, self.n_contexts, X, A))
        T = np.empty((F0, self.n_contexts, X, A, X))
        for c in range(self.n_contexts):
            Mc = self._compliance(marg, c)
            same = None if Mc is None else np.all(Mc == marg, axis=-1)[..., None]  # (F0, X, 1)
            if same is None or same.all():  # q_c leaves her alone: the interim model itself
                pi[:, c], T[:, c] = interim.pi_H, interim.T_X
                continue
            Jc = Mc[:, :, None, :] * act_given
            pi[:, c] = np.where(same, interim.pi_H, Jc.sum(-1))
            T[:, c] = np.where(same[..., None], interim.T_X, normalize(Jc)[0])
        self.pi_H = pi.reshape(self.n_features, X, A)
        self.T_X = T.reshape(self.n_features, X, A, X)
        self.T_px = t_px(self.pi_H, self.T_X)
        self._context_of_comm_state = np.asarray(self._contexts_of(comm_model), dtype=np.int64)
        self._feature_of_state = features.of_task_state * self.n_contexts
        self._response = self._response_table(params)
        for arr in (self.pi_H, self.T_X, self.T_px, self._response, self.b_x0):
            arr.setflags(write=False)

    # --- what a domain provides ----------------------------------------------------------------

    @abstractmethod
    def _compliance(self, marg: np.ndarray, c: int) -> np.ndarray | None:
        """A domain's (abstract: its subclass gives it)."""

    @abstractmethod
    def _contexts_of(self, comm_model) -> np.ndarray:
        """A domain's (abstract: its subclass gives it)."""

    # --- the model -----------------------------------------------------------------------------

    def _response_table(self, p) -> np.ndarray:
        """R[message + 1, x', u]: P(utterance slot u | x', a_RC) (the last slot is silence)
        (Sec. 6.3): unasked, she names her subgoal with p_a; asked, she answers with p_r, truly
        with p_t, else one of the others at random."""
        X = self.n_latent  # here the subgoals themselves
        eye = np.eye(X)
        unasked = np.concatenate([p.p_a * eye, np.full((X, 1), 1 - p.p_a)], axis=1)
        wrong = (1 - eye) * (1 - p.p_t) / (X - 1)
        asked = np.concatenate([p.p_r * (p.p_t * eye + wrong), np.full((X, 1), 1 - p.p_r)], axis=1)
        R = np.repeat(unasked[None], self.n_messages + 1, axis=0)
        R[self.ask + 1] = asked
        return R

    def features(self, s, s_rc_heard) -> np.ndarray:
        """s_F for task states s (K,) and comm states as she hears them, after this step's message
        (K,)."""
        return self._feature_of_state[s] + self._context_of_comm_state[s_rc_heard]

    def context(self, s_rc) -> np.ndarray:
        """The communication context of s_RC."""
        return self._context_of_comm_state[s_rc]

    def response(self, message) -> np.ndarray:
        """P(utterance u | x', a_RC) (K, X, X + 1) for messages (K,) (-1 = silence)."""
        return self._response[np.asarray(message) + 1]

    @property
    def subgoal_of(self) -> np.ndarray:
        """The subgoal of each latent value of a belief: here the latent values are the subgoals
        (a typed model, `planner.kitchen.typed_model`, has (theta, x_H) pairs)."""
        return np.arange(self.n_latent)

    def subgoal_marginal(self, belief) -> np.ndarray:
        """P(x_H) of a belief: the belief itself."""
        return np.asarray(belief, dtype=float)

    def theta_record(self, belief) -> None:
        """The log's `theta_belief`: none, this model has no person type."""
        return None

    def belief_update(self, b, s, s_rc_heard, a_h, utterance, message) -> np.ndarray:
        """Exact Bayes over the subgoals for one step: the belief over x_t (K, X), the task state
        s and comm state s_rc_heard (after the message) at t, the observed a_H and utterance (a
        subgoal, or none) -> the belief over x_{t+1} (K, X).

        b'(x') ∝ P(u | x', a_RC) sum_x b(x) pi_H(a_H | f, x) T_X(x' | x, f, a_H). Where the model
        gives the observation probability 0 it falls back: first it drops the utterance, then the
        action too (b' = T_px-predicted belief), then the prior b_x0; it never returns NaN."""
        b = np.asarray(b, dtype=float)
        a_h = np.asarray(a_h)
        # the slots of the response table's last axis: the subgoals, then silence (a model over
        # (theta, x_H) that borrows this method has more latent values than subgoals)
        u = utterance_slot(utterance, self._response.shape[-1] - 1)
        f = self.features(s, s_rc_heard)
        w = b * self.pi_H[f, :, a_h]  # (K, X)
        with_action = np.einsum("kx,kxy->ky", w, self.T_X[f, :, a_h])
        post = with_action * self.response(message)[np.arange(len(f)), :, u]  # (K, X')
        ok = post.sum(-1) > 0
        if not ok.all():
            no_a = np.einsum("kx,kxy->ky", b, self.T_px[f])
            fallback = np.where(
                (with_action.sum(-1) > 0)[:, None],
                with_action,
                np.where((no_a.sum(-1) > 0)[:, None], no_a, self.b_x0),
            )
            post = np.where(ok[:, None], post, fallback)
        return normalize(post)[0]
