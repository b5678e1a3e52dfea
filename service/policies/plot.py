"""PLOT: Pseudo-Label Optimism (Pacchiano et al., section 3, Algorithm 1)."""

from __future__ import annotations

import functools
import hashlib
import math
from typing import Any

import numpy as np
import torch

from service.policies.base import Decisions, Policy, row_keys
from service.policies.design import HiddenDesign
from service.policies.errors import ParameterError
from service.policies.network import MLP
from service.policies.trainer import Trainer

L2_LADDERS = ("zero_then_up", "down")  # l2_ladder's choices
COINS = ("constant", "decay", "gap", "bootstrap")  # coin's choices
MARGIN_COUNTS = ("labels", "leverage")  # margin_count's choices
BOOTSTRAP_TRAININGS = ("screen", "base")  # bootstrap_training's choices


def _is_count(value: object, low: int) -> bool:
    """Whether ``value`` is an integer of at least ``low`` (a bool is not one)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


class PLOT(Policy):
    """Decide with a clone of the base model trained to be optimistic about a few rejects.

    Each batch ``B_t``, after the base model ``theta_t`` has been fitted on the labelled data
    ``D_t`` (true labels only):

    1. toss a coin ``q_j ~ Bernoulli(epsilon_j)`` per applicant (``epsilon_j = epsilon`` in the
       paper; see ``coin``);
    2. pseudo set ``B~_t = {x_j : q_j = 1 and -kappa <= f_theta_t(x_j) < 0}`` (coin and base
       rejects, within a margin ``kappa`` of the boundary in logit space; ``kappa = inf`` is the
       paper; with a screen ``s_t`` the margin is on its logits, ``-kappa <= f_s_t(x_j) < 0``,
       and ``f_theta_t(x_j) < 0``, or only ``f_s_t(x_j) >= -kappa`` if ``screen_must_reject``
       is False; with ``margin_laplace``, the default, ``f >= -kappa`` reads
       ``(n sigmoid(f) + 1) / (n + 2) >= sigmoid(-kappa)`` over ``n`` labels, or the labels like
       ``x_j`` (``margin_count``), or ``1 / (n + 2) >= sigmoid(-kappa)`` with
       ``margin_novelty``; or, with ``margin_recurrence``, ``sigmoid(f_s_t(x_j)) >= 1 / (c_j +
       2)`` whatever the margin says, ``c_j`` the times the policy rejected ``x_j`` before;
       with ``margin_rejected`` a second margin, on the plain count, where ``c_j > 0``;
       every base reject before ``margin_after`` labels; with ``nu`` also ``f_theta_t(x_j) +
       nu w(x_j) >= 0``);
    3. clone ``theta_t`` and train the clone on the optimistic pseudo-label loss::

           L^C(theta) = sum_{(x, y) in D_t(R)} BCE(f_theta(x), y)
                        + W_t sum_{x in B~_t} BCE(f_theta(x), 1)

       where ``D_t(R)`` keeps the labelled points within distance ``R`` of some pseudo point;
    4. decide with the clone: accept iff ``f_clone(x) >= 0``.

    With an empty pseudo set the clone is the base model (the minimiser of ``L^C`` with no pseudo
    point is the MLE), so no clone is trained. Minibatches for the clone are drawn uniformly from
    ``D_t(R)`` and ``B~_t`` together and each term carries its weight; ``W = 1, R = inf`` is the
    paper's experimental setting ("simply adding the pseudo-label point to the dataset").

    Parameters
    ----------
    epsilon
        Probability of the coin (0.1).
    coin
        How the coin's probability is set. ``"constant"``: ``epsilon`` (the paper).
        ``"decay"``: ``epsilon / sqrt(t)``, ``t`` the batch's index (1 for the first batch with a
        model). ``"gap"``: SquareCB's probability of the action the model does not prefer
        (Foster and Rakhlin 2020, with K = 2 actions), ``1 / (2 + gamma_t |2 p_j - 1|)`` for a
        base reject with base probability of repayment ``p_j``, ``gamma_t = gamma sqrt(t)``,
        ``t`` the applicants decided so far (VW's count); ``epsilon`` is then unused. Its gap
        ``|2 p - 1|`` is the expected reward given up by lending instead of rejecting, so rejects
        far from the boundary are almost never tried and exploration fades as ``t`` grows.
        ``"bootstrap"``: Thompson sampling's probability that lending is right, estimated by
        ``K = bootstrap_members`` networks each fitted on its own online bootstrap of the
        labelled rows, with a randomized prior function (Osband et al. 2016 and 2018), and
        never below the constant coin::

            epsilon_j = max(epsilon, (1 / K) sum_k 1[f_k(x_j) + beta p_k(x_j) >= 0])

        the share of members that would lend to ``x_j``, ``p_k`` a fixed random network of
        member ``k`` and ``beta = bootstrap_prior``. Why: the constant coin tries every
        plausible reject alike, one the labelled data all but rule out as often as one they
        leave open; a member drawn from the bootstrap lends to a reject about as often as the
        data allow that it repays, so the share adds tries where a loan may well be right. The
        prior is what makes unfamiliar rejects tried at all: where there are no labels the
        fitted part ``f_k`` of every member extrapolates alike, and ``p_k`` differs from
        member to member there, while labelled rows make ``f_k`` cancel it. The floor
        ``epsilon`` is the constant coin's insurance: in the XOR trap every member extrapolates
        the unseen repayers' cluster as a default (linearly, from the clusters around it), and
        the share alone (``epsilon = 0``) escaped on none of 5 seeds without a prior and on 2
        to 4 with ``beta`` in 1-10 (docs/results/study/round17.md).
    bootstrap_members
        ``K`` of ``coin="bootstrap"`` (4). Each member starts from its own initial weights (a
        generator of its own, so the base model's are the default's), counts each labelled row
        ``w_ik ~ Poisson(1)`` times (drawn once, in the order the rows were learnt, from a
        third generator: the same rows give the same copies after a restart), and is fitted
        every decide (see ``bootstrap_training``), ``steps`` steps on minibatches of its
        copies, ``f_k`` fitted so that ``f_k + beta p_k`` fits the labels. ``K`` more base
        fits per decide; the members' fitted weights are in the checkpoint (their priors come
        from the seed).
    bootstrap_training
        How the members are fitted with ``coin="bootstrap"``: ``"screen"`` (the default), as
        the screen is (Adam with the L2 ``screen_weight_decay``; without a screen, as the base
        model); ``"base"``, as the base model that decides is (its ``optimizer`` and L2: with
        ``l2_candidates > 1`` the selected candidate's), so that the share is a posterior of
        that model.
    bootstrap_prior
        ``beta`` of ``coin="bootstrap"`` (3, the value round 17 chose on the XOR trap): the
        scale of the members' prior functions, random networks drawn as the base network is
        initialised; 0: none. (Not ``prior``, which is a Gaussian prior on the weights of
        every fit.)
    gamma
        ``gamma`` of ``coin="gap"`` (10, VW's ``--gamma_scale`` default, as ``vw_squarecb``).
    weight
        ``W``, the pseudo-label weight with ``weight_schedule="constant"`` (1).
    radius
        ``R``, the focus radius; None (or ``inf``) keeps all labelled data, ``R = inf``. None is
        how JSON, which has no infinity, spells it.
    clone_steps
        Adam steps of the clone per batch (100); None means 8x ``steps`` (the authors' budget).
    pseudo_draws
        None (the default): the clone's minibatches draw uniformly from ``D_t(R)`` and the
        pseudo points together, so over ``clone_steps`` steps of ``batch_size`` rows each
        pseudo point is drawn about ``clone_steps batch_size / n`` times: the optimism fades
        as ``1 / n`` (docs/RESULTS.md, round 18). A number ``D``: each pseudo point fills
        exactly ``D`` of the clone's minibatch slots, drawn uniformly without replacement, and
        the other slots draw from ``D_t(R)`` alone, so the optimism's strength no longer
        depends on how many loans the book has labelled (``D = 3`` is the uniform draw's at
        about 1,000 labels). Off by default: in round 19's probe (docs/RESULTS.md; three
        seeds, one to two standard errors) ``D = 1`` earned more on Bank and MNIST and less on
        Adult, and left PLOT in the XOR trap on every seed (a pseudo point drawn once cannot
        lift an unseen cluster).
    margin
        ``kappa`` (4): only base rejects with logit ``>= -kappa`` (on the screen's logits if
        there is one: probability of repayment ``>= sigmoid(-4) = 1.8%``, on Laplace's rule
        with ``margin_laplace``) may be pseudo-labelled; None: every base reject (the paper).
    screen_weight_decay
        ``lambda_s`` (1e-4), or None: the margin is measured on the base model's logits. A
        number: on the logits of a *screen*, a second network from the same initial weights,
        fitted each batch on the base model's own minibatches but with Adam's coupled L2
        ``lambda_s`` (``optimizer="adam"``, whatever ``optimizer`` is); a base reject is then
        pseudo-labelled only if the screen rejects it too, within the margin:
        ``-kappa <= f_screen(x) < 0``. Why: the margin is a statement about a probability, so
        it needs logits whose scale does not depend on how the base model is regularised. Under
        decoupled weight decay (``optimizer="adamw"``, which fits MNIST's faint pixels that
        Adam's L2 erases) the base model puts applicants it has never seen (the XOR trap's
        unseen repayers) far below the boundary, out of any fixed margin; Adam's L2 keeps a
        network's logits moderate where data are few, so on the screen they stay within reach
        (docs/RESULTS.md, round 7). One more base fit per decide.
    screen_must_reject
        With a screen: True, a base reject is pseudo-labelled only if the screen rejects it too
        (within the margin); False, also if the screen would lend to it, ``f_screen(x) >= 0``:
        the applicants the two networks disagree about. Why False: where PLOT stalls on Bank
        (docs/RESULTS.md, round 8) its AdamW base model rejects almost everyone, while the
        screen would lend to more of the base's rejects than the policy lends to at all; with
        True no coin can ever reach them. No effect without a screen. Off by default: it
        seemed to remove the stalls in rounds 8 and 9 but failed both confirmations (round 9:
        1.2% less on Adult than the default), and in round 10 it stalled on 3 of 16 Bank seeds.
    margin_laplace
        True (the default): the margin is on Laplace's rule of succession, with the screen's
        probability ``p(x)`` (the base model's without a screen) counted as the ``n``
        labelled points it was fitted on,
        ``p'(x) = (n p(x) + 1) / (n + 2) >= sigmoid(-kappa)``. False: on ``p(x)`` as it is
        (the default until round 11). Why: ``n`` labels cannot tell a probability below about
        ``1 / n`` from one at ``1 / n``, so while ``n + 2 <= 1 / sigmoid(-kappa)`` (up to 53
        labels at ``kappa = 4``) every reject is plausible, and the margin tightens to
        ``sigmoid(-kappa)`` as labels arrive. Without it, a first batch with no repayer (on
        Bank, where 89% default, 0.89^32 = 2% of starts) leaves a model, and its screen, sure
        that everyone defaults: no reject within the margin, no pseudo point, no loan and so
        no new label, and PLOT stalls for good (docs/RESULTS.md, rounds 10 and 11; on MNIST
        too). Chosen in round 11 (seeds 175-190). With ``decide_with="band"`` the band is
        then every base reject while ``n`` is that small.
    margin_count
        What ``n`` counts in Laplace's rule (``margin_laplace``). ``"labels"`` (the default):
        every label, one ``n`` for the batch. ``"leverage"``: the labels *like this
        applicant*, ``n_x = df / h(x)``, with ``h(x) = phi(x)^T A^-1 phi(x)`` the leverage of
        ``phi(x) = [relu(W1^T x + b1), 1]``, the screen's hidden features (the base model's
        without a screen), ``A = I + sum_i phi(x_i) phi(x_i)^T`` over the labelled rows, each
        at the screen's weights when its label arrived (Neural-LinUCB's design,
        :class:`~service.policies.design.HiddenDesign`), and ``df = tr(A^-1 (A - I))``, which
        is ``n`` times their mean leverage. So ``n_x`` is about ``n`` for an applicant like the
        labelled ones (above ``n`` for the most typical, so there the margin closes sooner than
        with the plain count) and a few for one unlike any: labels elsewhere cannot close the
        margin on it. In the XOR trap a scratch probe (two seeds) found an ``n_x`` of 3-5 for
        the unseen cluster's rejects and 30-100 for the others (docs/RESULTS.md, round 20).
        Costs a ``(hidden + 1)^2`` design, in the checkpoint too, whatever the number of
        labels.
    margin_after
        The labels from which on the margin applies (0, the default: from the first); before,
        every base reject may be pseudo-labelled. Why: the leverage count with a tighter margin
        closes the margin on a familiar reject sooner than the plain count does, so after a
        first batch with no repayer it can stall as the plain margin did (round 10). The
        default's own margin (Laplace's rule, plain count, ``kappa = 4``) is open on every
        reject while ``n + 2 <= 1 + e^4``, up to 53 labels; ``margin_after=53`` gives another
        margin that window but for its last label (docs/RESULTS.md, round 21), and
        ``margin_after=54`` all of it.
    margin_novelty
        False (the default): Laplace's margin counts the screen's probability. True: it counts
        only the labels, as if the screen said 0, ``1 / (n + 2) >= sigmoid(-kappa)``: a reject
        is plausible while at most ``e^kappa - 1`` labels (53.6 at ``kappa = 4``) are like it
        (``margin_count``), whatever the screen says of it. Why: from an incumbent's book the
        default's pseudo-labelled loans lose about what the optimism costs against greedy with
        the same training (docs/results/study/probe23_incumbent.md), while what the XOR trap
        needs is the optimism on the cluster no label has reached. With the leverage count
        this keeps the optimism there only; with the plain count it is a window through the
        first 53 labels. Needs a margin and ``margin_laplace``. Off by default: in round 22 (seeds
        244-248) ``margin_count="leverage", margin_after=54`` with it was ahead on the three
        full books and behind on the 3,000-row ones (-157 in sum), and from an incumbent's
        book behind on MNIST; rerun on seeds 255-259 it was level or behind on the full books
        too, so that lead was its seeds (docs/RESULTS.md).
    margin_recurrence
        False (the default). True: a base reject is plausible also when the policy has rejected
        that very applicant ``c`` times before and the screen's probability ``p`` pays for one
        loan over its recurrences, ``p >= 1 / (c + 2)``, whatever the margin says. Why:
        lending once costs ``1 - 2p`` in expectation, and a repayer found (probability ``p``)
        is lent to on each later application, about ``c`` more if it comes back as often as it
        has: ``(2p - 1) + p c >= 0``. A replay draws each row of a book about ``T B / rows``
        times (about 21 on 3,000 rows over 2,000 batches of 32, 6 on MNIST's 10,000, one or two
        on Adult's and Bank's), and a label bought on a reject is used on each. An applicant is
        its exact row (a 64-bit hash of it). ``c`` counts the policy's own rejections, before
        the server's ``max_exploratory``, exploration budget and rules (a row a rule refuses
        never reaches the policy; in shadow mode the policy's, not the incumbent's). With
        ``decide_with="band"`` it widens the band too. It is in the checkpoint, which grows by
        16 bytes per distinct applicant rejected (about 1 MB after 64,000); the server's
        checkpoint limit does not bound it. Needs a margin. Off by default: in round 23 (seeds
        255-259) round 22's candidate with it was behind the default on the three full books
        and on the 3,000-row ones in sum; in round 24 (seeds 260-264) it changed no decision of
        round 21's candidate on Adult and Bank and moved its reward on the 3,000-row books by
        less than a standard error (docs/RESULTS.md).
    margin_rejected
        None (the default): one margin for every reject. A number ``kappa'``: a reject the
        policy has rejected before (``c >= 1``, counted as for ``margin_recurrence``) is
        plausible within ``kappa'`` on Laplace's rule with the plain count, ``(n p + 1) / (n +
        2) >= sigmoid(-kappa')`` over all ``n`` labels, whatever ``margin_count`` and
        ``margin_novelty`` say; a first-time applicant within ``margin`` as usual. Why: a label
        bought on an applicant who comes back is used at each return, one bought on a
        first-time applicant mostly through its neighbours; a replay draws each row about ``T
        B / rows`` times. ``margin=2`` with the leverage count gained on the full books (rounds
        20-25) and lost on the 3,000-row ones, where nearly every reject has been rejected
        before; ``margin_rejected=4`` gives those the default's margin. The counts are in the
        checkpoint as for ``margin_recurrence``. Needs a margin and ``margin_laplace``. Off by
        default: in round 26 (seeds 275-294) ``margin_count=leverage, margin=2,
        margin_after=53, margin_rejected=4`` was ahead on the 3,000-row books in sum and
        behind on Adult and MNIST by more than a standard error (docs/RESULTS.md).
    nu
        None (the default): no uncertainty band. A number: a reject may be pseudo-labelled only
        if it is within ``nu`` widths of the boundary, ``f(x) + nu w(x) >= 0``, with ``w(x)``
        NeuralUCB's width ``sqrt(g(x)^T Z^-1 g(x) / hidden)`` of the base network's gradient
        feature ``g``, ``Z = I + sum_i g(x_i) g(x_i)^T`` (diagonal) over the labelled points
        as they arrive (:class:`~service.policies.neuralucb.NeuralUCB`'s design). A reject
        like many already labelled has a small width and is not tried again; a novel one is.
    clone_weight_decay
        L2 penalty of the clone's training; None: the base model's ``weight_decay``. A stronger
        one keeps the clone from memorising a pseudo point its labelled neighbours contradict.
    clone_anchor
        None (the default): the clone's only penalty is its L2, a pull toward zero. A number
        ``mu > 0``: the clone's loss also has the proximal term ``(mu / 2) |theta - theta_t|^2``,
        a pull toward the base weights ``theta_t`` it was copied from (its trainer adds
        ``mu (theta - theta_t)`` to the gradient, besides the L2)::

            L^C_mu(theta) = L^C(theta) / n + (mu / 2) |theta - theta_t|^2

        ``n`` the rows it trains on (the trainer's loss is a mean). Why: with the L2 alone the
        labelled rows barely constrain a pseudo point's gradient direction, so the clone's
        optimum lends to every near-boundary reject (docs/RESULTS.md, round 4). Linearised
        around ``theta_t``, the anchored clone raises the logit at a pseudo point ``x`` by
        about ``(W / n) (1 - sigmoid(f(x))) g^T (H + mu I)^-1 g``, ``g`` the base network's
        gradient at ``x`` and ``H`` the mean curvature of the labelled loss: a bonus that is
        large only for applicants unlike the labelled data, with ``mu`` setting its scale as
        NeuralUCB's ridge does (and fading as ``1 / n`` where ``mu`` dominates ``H``). Off by
        default: in round 5 (docs/results/study/round5.md) ``mu = 0.1`` earned more on Bank and
        MNIST and less on Adult, and left PLOT trapped in the XOR scenario on 4 of 5 seeds.
    decide_with
        ``"clone"``: the clone decides the whole batch (Algorithm 1). ``"selected"``: the clone
        decides only the pseudo-labelled points and the base model the others (the authors' code).
        ``"band"``: the clone decides the pseudo points and every base reject within the margin
        (``f_theta_t(x) < 0`` and ``f_screen(x) >= -kappa``, coin or not), the base model the
        others. Why: the clone's optimism spills past the pseudo points, and that spill is how
        PLOT escapes a trap (a few pseudo-labelled repayers of an unseen cluster lift the whole
        cluster); but it also reaches rejects the screen is sure of, where it lends to
        defaulters (on MNIST, docs/RESULTS.md round 8), and base accepts, which it may turn down.
        ``"band"`` keeps the spill where the margin says a loan is plausible.
    weight_schedule
        ``"constant"`` (``W_t = weight``) or ``"theorem"``: Theorem 1's
        ``W_t = max(4 sqrt(t ln(6 t^2 ln t / delta)), ((mu(tau)/2 + 1/4) A_t - D_t)
        / (3/4 - mu(tau)/2))`` per pseudo point, with ``A_t`` and ``D_t`` the labelled points and
        labelled positives within ``R`` of it and ``t`` the number of applicants decided so far.
    tau, delta
        The margin and confidence of the theorem schedule.
    prior
        ``lambda`` of a fixed Gaussian prior on the weights (0: none): every fit, the base
        model's and the clone's, adds ``lambda / n`` to its L2, ``n`` the rows it trains on (the
        MAP estimate, see :class:`~service.policies.trainer.Trainer`). Strong regularisation
        while labels are scarce, fading as they accumulate; with ``weight_decay=0`` it is the
        whole penalty.
    l2_candidates
        ``K``, how many base networks to keep (1, the default: one, with ``weight_decay``). With
        ``K >= 2`` PLOT chooses the base model's L2 online by prequential model selection
        (Dawid 1984): ``K`` networks from the same initial weights, with the L2 ladder
        ``lambda_1 = weight_decay``, ``lambda_2 = 0``, ``lambda_k = weight_decay 10^(k-2)``
        (``k >= 3``; ``K = 3`` at ``weight_decay=1e-4`` is {1e-4, 0, 1e-3}; ``l2_ladder``
        gives another), are each
        fitted ``steps`` steps every decide on the same minibatches. Each outcome ``(x, y)``
        is scored, as it arrives, by every candidate's prediction of it, which is out of
        sample (the candidates were last fitted before ``y`` was known; with delayed outcomes
        too)::

            L_k(t) = sum_{(x, y) learnt before batch t} BCE(f_{theta_k}(x), y)
            theta_t = theta_{k_t},    k_t = argmin_k L_k(t)  (ties: the lowest k)

        and the candidate with the lowest cumulative log-loss is the base model ``theta_t`` of
        the batch: the coin, the margin, the pseudo set and the clone (cloned from it, trained
        with its L2 unless ``clone_weight_decay`` is set) all use it. No per-data-set tuning:
        the data choose the L2. ``K`` times the base training per decide; every candidate's
        weights and score are in the checkpoint. Not the default: on the selection seeds
        (docs/results/study/round3.md) log-loss chose 1e-3 nearly throughout and never 0, which
        paid on Adult and cost on Bank and MNIST.
    l2_ladder
        The candidates' L2 with ``l2_candidates > 1``: ``"zero_then_up"`` (the default), the
        ladder above; ``"down"``, decades below ``weight_decay``,
        ``lambda_k = weight_decay 10^-(k-1)`` (``K = 2`` at the default 0.1: {0.1, 0.01}),
        so that every candidate is regularised and the choice is one of strength.
    l2_score
        What ``L_k`` sums over the outcomes with ``l2_candidates > 1``: ``"log_loss"`` (the
        default), ``BCE(f_{theta_k}(x), y)`` as above, a proper scoring rule of the probability;
        ``"reward"``, the negated reward the candidate's own decision would have earned,
        ``-1[f_{theta_k}(x) >= 0] (2 y - 1)`` (lend: +1 repaid, -1 default; reject: 0), which
        scores only the side of the boundary, what the lender is paid for.
    loss_budget
        ``alpha``, a budget for the exploration's realised losses (None, the default: none).
        Each outcome is booked, as it arrives, to the exploratory loans if the base model
        that decided its batch rejects it (the clone lent where the base model would not:
        ``exploratory`` in the decisions), else to the other loans; ``E_t`` and ``G_t`` are
        the two accounts' realised rewards (+1 repaid, -1 default). PLOT pseudo-labels, in
        Algorithm 1's step 2, only while the exploration has lost at most ``alpha`` of what
        the other loans earned::

            E_t >= -(alpha max(G_t, 0) + c),    c = loss_allowance

        Otherwise the pseudo set is empty and the base model decides, until the other loans'
        earnings raise the budget again or exploratory loans still out repay. The conservative
        bandits' constraint (Wu et al., 2016) in a lender's terms: exploration is paid from
        the profit it leaves, not from capital. Where the optimism's loans repay (the XOR trap:
        the unseen repayers) the budget never binds. A loan is booked by the base model of
        its outcome's arrival, which is the one that decided it when outcomes come before the
        next decide (with delays, the base model may have moved on since). Rows learnt before
        any model decided (the accept-all start, a history imported first) are the other
        loans'. Limitation: every row learnt after the first decide is booked the same way,
        so a loan book imported later, or a shadow policy's incumbent loans, would be booked
        as if this policy had decided them; the option is a study variant (round 16, not
        adopted), not meant for those. Both accounts are in the checkpoint.
    loss_allowance
        ``c``, what the exploration may lose before the other loans have earned anything (32,
        in loans: one batch of the paper's size), with ``loss_budget``.
    hidden, lr, steps, batch_size, seed, weight_decay, optimizer
        The base network and its training, as in :class:`~service.policies.base.Policy`;
        here the base model trains with decoupled weight decay by default
        (``optimizer="adamw"``, ``weight_decay=0.1``: every weight shrinks by ``1 - lr lambda``
        a step; the other policies default to Adam with no decay). The clone trains with the
        same ``optimizer``; the screen with Adam's L2.

    Notes
    -----
    The defaults (100 clone steps, decoupled weight decay 0.1, a screen with Adam's L2 1e-4,
    ``kappa = 4`` on the screen and on Laplace's rule, the clone deciding) were chosen on seeds
    that no reported table uses (docs/RESULTS.md, "The PLOT study": 100-101 for the clone's
    budget, the margin and the L2; round 7, 115-122, for the screen and the decay; round 11,
    175-190, for Laplace's rule), one setting for every data
    set, and so that PLOT still escapes the XOR trap that holds greedy (a tighter margin,
    ``kappa = 2``, leaves it trapped on some seeds: the repayers it has never seen sit far
    below the boundary). Why these: without regularisation the base network's logits run off
    to below -20 on data it has memorised, so "how far from the boundary" means nothing, and an
    800-step clone memorises any single pseudo point whatever its neighbours say: the optimism
    lends to pseudo-labelled defaulters nearly as often as to repayers. Decoupled decay keeps
    the fit that MNIST needs and the calibration that Adult and Bank need (Adam's coupled L2
    erases the weights that gradients barely move, such as MNIST's faint pixels); the screen
    keeps the margin on a scale where ``kappa`` means a probability, and the margin spends no
    exploration on rejects the screen is sure of (on Bank, where 89% default, most of them).
    Laplace's rule keeps a few labels from closing the margin: after a first batch with no
    repayer, the plain margin excludes every reject forever. Until round 11 the margin was on
    the screen's probability as it is: ``plot:margin_laplace=false``. Until round 7 the default
    was Adam's L2 1e-4 on the base itself with ``kappa = 6`` (and the plain margin):
    ``plot:optimizer=adam:weight_decay=0.0001:screen_weight_decay=None:margin=6`` with
    ``:margin_laplace=false``. The
    authors' settings remain the preset :class:`~service.policies.plot_paper.PaperPLOT`
    (``plot_paper``).

    Examples
    --------
    >>> import numpy as np
    >>> policy = PLOT(n_features=2, epsilon=0.5, seed=1)
    >>> X = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [0.0, 2.0]], dtype=np.float32)
    >>> bool(policy.decide(X).accept.all())  # cold start
    True
    >>> policy.learn(X, np.array([0, 0, 1, 0]))
    >>> decisions = policy.decide(X)
    >>> bool((decisions.pseudo_labelled <= (decisions.p_base < 0.5)).all())
    True
    """

    def __init__(
        self,
        n_features: int,
        epsilon: float = 0.1,
        weight: float = 1.0,
        radius: float | None = None,
        clone_steps: int | None = 100,
        pseudo_draws: int | None = None,
        decide_with: str = "clone",
        margin: float | None = 4.0,
        screen_weight_decay: float | None = 1e-4,
        screen_must_reject: bool = True,
        margin_laplace: bool = True,
        margin_count: str = "labels",
        margin_after: int = 0,
        margin_novelty: bool = False,
        margin_recurrence: bool = False,
        margin_rejected: float | None = None,
        clone_weight_decay: float | None = None,
        clone_anchor: float | None = None,
        weight_schedule: str = "constant",
        tau: float = 0.5,
        delta: float = 0.1,
        coin: str = "constant",
        bootstrap_members: int = 4,
        bootstrap_training: str = "screen",
        bootstrap_prior: float = 3.0,
        gamma: float = 10.0,
        prior: float = 0.0,
        nu: float | None = None,
        l2_candidates: int = 1,
        l2_score: str = "log_loss",
        l2_ladder: str = "zero_then_up",
        loss_budget: float | None = None,
        loss_allowance: float = 32.0,
        hidden: int = 40,
        lr: float = 0.01,
        steps: int = 100,
        batch_size: int = 32,
        seed: int = 0,
        weight_decay: float = 0.1,
        optimizer: str = "adamw",
    ):
        if decide_with not in ("clone", "selected", "band"):
            raise ValueError(
                f"decide_with must be 'clone', 'selected' or 'band', got {decide_with!r}"
            )
        if weight_schedule not in ("constant", "theorem"):
            raise ValueError(
                f"weight_schedule must be 'constant' or 'theorem', got {weight_schedule!r}"
            )
        if not _is_count(margin_after, 0):
            raise ValueError(f"margin_after must be an integer >= 0, got {margin_after!r}")
        if margin_count not in MARGIN_COUNTS:
            raise ValueError(f"margin_count must be one of {MARGIN_COUNTS}, got {margin_count!r}")
        if coin not in COINS:
            raise ValueError(f"coin must be one of {COINS}, got {coin!r}")
        if not (isinstance(bootstrap_members, int) and bootstrap_members >= 1):
            raise ValueError(
                f"bootstrap_members must be an integer >= 1, got {bootstrap_members!r}"
            )
        if bootstrap_training not in BOOTSTRAP_TRAININGS:
            raise ValueError(
                f"bootstrap_training must be one of {BOOTSTRAP_TRAININGS}, "
                f"got {bootstrap_training!r}"
            )
        if not (0 <= bootstrap_prior < math.inf):
            raise ValueError(f"bootstrap_prior must be finite and >= 0, got {bootstrap_prior}")
        if not (0 < gamma < math.inf):
            raise ValueError(f"gamma must be a positive finite number, got {gamma}")
        if nu is not None and not (0 < nu < math.inf):
            raise ValueError(f"nu must be a positive finite number or None, got {nu}")
        if not (0 <= prior < math.inf):
            raise ValueError(f"prior must be finite and >= 0, got {prior}")
        if pseudo_draws is not None and not _is_count(pseudo_draws, 1):
            raise ValueError(f"pseudo_draws must be an integer >= 1 or None, got {pseudo_draws!r}")
        if not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        if weight <= 0 or (radius is not None and radius <= 0):
            raise ValueError("weight and radius must be positive")
        if margin is not None and not (0 < margin < math.inf):
            raise ValueError(f"margin must be a positive finite number or None, got {margin}")
        if screen_weight_decay is not None and not (0 <= screen_weight_decay < math.inf):
            raise ValueError(
                f"screen_weight_decay must be finite and >= 0 or None, got {screen_weight_decay}"
            )
        if clone_weight_decay is not None and not (0 <= clone_weight_decay < math.inf):
            raise ValueError(
                f"clone_weight_decay must be finite and >= 0, got {clone_weight_decay}"
            )
        if clone_anchor is not None and not (0 < clone_anchor < math.inf):
            raise ValueError(
                f"clone_anchor must be a positive finite number or None, got {clone_anchor}"
            )
        if not (isinstance(l2_candidates, int) and l2_candidates >= 1):
            raise ValueError(f"l2_candidates must be an integer >= 1, got {l2_candidates!r}")
        if l2_score not in ("log_loss", "reward"):
            raise ValueError(f"l2_score must be 'log_loss' or 'reward', got {l2_score!r}")
        if loss_budget is not None and not (0 <= loss_budget < math.inf):
            raise ValueError(f"loss_budget must be finite and >= 0 or None, got {loss_budget}")
        if not (0 <= loss_allowance < math.inf):
            raise ValueError(f"loss_allowance must be finite and >= 0, got {loss_allowance}")
        if l2_ladder not in L2_LADDERS:
            raise ValueError(f"l2_ladder must be one of {L2_LADDERS}, got {l2_ladder!r}")
        if l2_candidates > 1 and not weight_decay > 0:
            raise ParameterError(
                "l2_candidates > 1 needs weight_decay > 0 (the ladder's unit)",
                "l2_candidates",
                "weight_decay",
            )
        if (
            l2_ladder == "zero_then_up"
            and l2_candidates > 2
            and weight_decay * 10 ** (l2_candidates - 2) > 10
        ):
            raise ParameterError(
                f"l2_candidates={l2_candidates} puts the ladder's top L2 "
                f"{weight_decay * 10 ** (l2_candidates - 2):g} above 10",
                "l2_candidates",
                "weight_decay",
            )
        # the options that change how Laplace's margin counts mean nothing without it
        counting = {"margin_count": margin_count == "leverage", "margin_novelty": margin_novelty}
        for name, used in counting.items():
            if used and (margin is None or not margin_laplace):
                raise ParameterError(
                    f"{name} changes how Laplace's margin counts: it needs a margin and "
                    "margin_laplace",
                    name,
                    "margin",
                    "margin_laplace",
                )
        if margin_recurrence and margin is None:
            raise ParameterError(
                "margin_recurrence widens a margin: it needs one", "margin_recurrence", "margin"
            )
        if margin_rejected is not None:
            if not (0 < margin_rejected < math.inf):
                raise ParameterError(
                    f"margin_rejected must be a positive finite number or None, got "
                    f"{margin_rejected}",
                    "margin_rejected",
                )
            if margin is None or not margin_laplace:
                raise ParameterError(
                    "margin_rejected is a second margin on Laplace's rule: it needs a margin "
                    "and margin_laplace",
                    "margin_rejected",
                    "margin",
                    "margin_laplace",
                )
        super().__init__(n_features, hidden, lr, steps, batch_size, seed, weight_decay, optimizer)
        self.epsilon = epsilon
        self.weight = weight
        self.radius = radius
        self.clone_steps = clone_steps
        self.pseudo_draws = pseudo_draws
        self.decide_with = decide_with
        self.margin = margin
        self.screen_weight_decay = screen_weight_decay
        self.screen_must_reject = screen_must_reject
        self.margin_laplace = margin_laplace
        self.margin_count = margin_count
        self.margin_after = margin_after
        self.margin_novelty = margin_novelty
        self.margin_recurrence = margin_recurrence
        self.margin_rejected = margin_rejected
        self.clone_weight_decay = clone_weight_decay
        self.clone_anchor = clone_anchor
        self.weight_schedule = weight_schedule
        self.tau = tau
        self.delta = delta
        self.coin = coin
        self.bootstrap_members = bootstrap_members
        self.bootstrap_training = bootstrap_training
        self.bootstrap_prior = bootstrap_prior
        self.gamma = gamma
        self.prior = prior
        self.nu = nu
        self.l2_candidates = l2_candidates
        self.l2_score = l2_score
        self.l2_ladder = l2_ladder
        self.loss_budget = loss_budget
        self.loss_allowance = loss_allowance
        # the realised rewards of the exploratory loans, E_t, and of the others, G_t (loss_budget)
        self._exploration_reward = 0.0
        self._other_reward = 0.0
        # NeuralUCB's diagonal design of the labelled gradient features (ridge 1), if nu is set
        self._z_diag = torch.ones_like(self._model.theta) if nu is not None else None
        # margin_count="leverage": the design of the margin network's hidden features over the
        # labelled rows, each at the weights of its arrival
        self._leverage_design = HiddenDesign(hidden) if margin_count == "leverage" else None
        # margin_recurrence, margin_rejected: how many times each applicant (its row's hash)
        # was rejected
        self._rejections: dict[int, int] = {}
        self._optimistic_model = self._model
        # the screen (screen_weight_decay): a second network from the same initial weights,
        # trained with Adam's coupled L2, on whose logits the margin is measured
        self._screen = None if screen_weight_decay is None else self._model.clone()
        self._screen_trainer = (
            None
            if screen_weight_decay is None
            else self._trainer_with(screen_weight_decay, prior, optimizer="adam")
        )
        if prior:  # the base model's fits are MAP estimates under the prior
            self._trainer = self._trainer_with(weight_decay, prior)
        # the clone's own L2, so that one pseudo point cannot simply be memorised
        self._clone_trainer = (
            self._trainer
            if clone_weight_decay is None
            else self._trainer_with(clone_weight_decay, prior, decay_name="clone_weight_decay")
        )
        # prequential selection of the base model's L2 (l2_candidates > 1): the candidates, from
        # the same initial weights, their trainers, and each one's cumulative out-of-sample
        # log-loss; self._model is the selected one
        self._candidates = [self._model]
        self._candidate_trainers = [self._trainer]
        for l2 in self.l2_strengths()[1:]:
            self._candidates.append(self._model.clone())
            self._candidate_trainers.append(self._trainer_with(l2, prior))
        self._l2_loss = torch.zeros(l2_candidates, dtype=torch.float64)
        self._selected = 0
        # coin="bootstrap": the members and their fixed priors, from initial weights of their
        # own, and per member and labelled row its Poisson(1) copies (drawn as rows first
        # reach a fit, in row order)
        self._members: list[MLP] = []
        self._member_priors: list[MLP] = []
        self._member_copies = np.zeros((bootstrap_members, 0), dtype=np.int32)
        self._copies_rng = np.random.default_rng([seed, 2])
        if coin == "bootstrap":
            init = np.random.default_rng([seed, 1])
            self._members = [MLP(n_features, hidden, init) for _ in range(bootstrap_members)]
            self._member_priors = [MLP(n_features, hidden, init) for _ in self._members]

    def l2_strengths(self) -> list[float]:
        """The candidates' L2, by ``l2_ladder``: ``weight_decay``, 0, then
        ``weight_decay x 10^(k-2)``; or ``weight_decay x 10^-(k-1)``."""
        if self.l2_ladder == "down":
            return [self.weight_decay / 10**k for k in range(self.l2_candidates)]
        ladder = [self.weight_decay, 0.0]
        ladder += [self.weight_decay * 10 ** (k - 2) for k in range(3, self.l2_candidates + 1)]
        return ladder[: self.l2_candidates]

    @property
    def selected_l2(self) -> float:
        """The L2 of the base model that decides the next batch (``weight_decay`` if K = 1)."""
        return self.l2_strengths()[self._selected]

    def _fit(self) -> None:
        if self._screen is not None:
            # the screen on the base model's minibatches (the generator rewound after it), so
            # the two differ only in how they are regularised
            assert self._screen_trainer is not None
            start = self._rng.bit_generator.state
            self._fit_base_like(self._screen, self._screen_trainer)
            self._rng.bit_generator.state = start
        if self.l2_candidates == 1:
            super()._fit()
        else:
            # every candidate on the same minibatches (the generator rewound before each), so
            # they differ only in their L2; the stream then moves on as one fit's would
            start = self._rng.bit_generator.state
            for net, trainer in zip(self._candidates, self._candidate_trainers, strict=True):
                self._rng.bit_generator.state = start
                self._fit_base_like(net, trainer)
            # the candidate with the lowest out-of-sample loss (the first of equal ones)
            self._use(int(torch.argmin(self._l2_loss)))
        self._fit_members()

    def _fit_members(self) -> None:
        """Fit each bootstrap member (``coin="bootstrap"``) on its resample of the labelled
        rows, row ``i`` counted ``w_ik`` times, with its prior's logits as offsets."""
        if not self._members:
            return
        n, drawn = self._buffer.n, self._member_copies.shape[1]
        if drawn < n:  # the rows learnt since the last fit, in row order
            new = self._copies_rng.poisson(1.0, (n - drawn, self.bootstrap_members))
            self._member_copies = np.concatenate([self._member_copies, new.T.astype(np.int32)], 1)
        trainer = self._member_trainer()
        for k, member in enumerate(self._members):
            rows = np.repeat(np.arange(n), self._member_copies[k])
            if len(rows):  # all n rows drawn 0 times: nothing to fit yet
                trainer.fit(
                    member,
                    self._buffer.X,
                    self._buffer.y,
                    rows,
                    self.steps,
                    self._rng,
                    offset=functools.partial(self._prior_logits, k),
                )

    def _member_trainer(self) -> Trainer:
        """How the members are fitted: as the screen, or as the base model that decides
        (``bootstrap_training``; the selected candidate's with ``l2_candidates > 1``)."""
        if self.bootstrap_training == "screen" and self._screen_trainer is not None:
            return self._screen_trainer
        return self._candidate_trainers[self._selected]

    def _prior_logits(self, k: int, X: torch.Tensor) -> torch.Tensor:
        """``beta p_k(x)``, member ``k``'s fixed prior logits."""
        return self.bootstrap_prior * self._member_priors[k].logits(X)

    def _members_lend(self, X: torch.Tensor) -> torch.Tensor:
        """Per member and row, whether ``f_k(x) + beta p_k(x) >= 0``, shape ``(K, n)``."""
        return torch.stack(
            [net.logits(X) + self._prior_logits(k, X) >= 0 for k, net in enumerate(self._members)]
        )

    def _use(self, k: int) -> None:
        """Make candidate ``k`` the base model."""
        self._selected = k
        self._model = self._candidates[k]
        if self.clone_weight_decay is None:  # the clone continues the selected fit
            self._clone_trainer = self._candidate_trainers[self._selected]

    def _book_outcomes(self, X: torch.Tensor, y: torch.Tensor) -> None:
        """Add the outcomes' rewards to ``E_t`` (the base model rejects them) or to ``G_t``
        (``loss_budget``)."""
        reward = 2 * y - 1
        base_rejects = (
            self._model.logits(X) < 0
            if self._version > 0  # else no model decided them: the accept-all start, a history
            else torch.zeros(len(reward), dtype=torch.bool)
        )
        self._exploration_reward += float(reward[base_rejects].sum())
        self._other_reward += float(reward[~base_rejects].sum())

    def _may_explore(self) -> bool:
        """Whether the exploration's losses are within ``loss_budget`` (or there is none)."""
        if self.loss_budget is None:
            return True
        budget = self.loss_budget * max(self._other_reward, 0.0) + self.loss_allowance
        return self._exploration_reward >= -budget

    @property
    def _counts_rejections(self) -> bool:
        """Whether the margin reads how often the policy rejected each applicant."""
        return self.margin_recurrence or self.margin_rejected is not None

    def _on_decided(self, X: torch.Tensor, decisions: Decisions) -> None:
        if self._counts_rejections:
            for key in self._applicant_keys(X)[~decisions.accept].tolist():
                self._rejections[key] = self._rejections.get(key, 0) + 1

    def _decide(self, X: torch.Tensor) -> Decisions:
        # 1. the base model theta_t has just been fitted on D_t (Policy.decide); the coins
        base_logits = self._model.logits(X)
        coin = torch.from_numpy(self._rng.random(len(X)) < self._coin_probability(X, base_logits))
        # 2. pseudo set: the coin-selected candidates (base rejects within the margin), while
        # the exploration is within its budget
        screen_logits = base_logits if self._screen is None else self._screen.logits(X)
        pseudo = coin & self._pseudo_candidates(X, base_logits, screen_logits)
        pseudo &= self._may_explore()
        if not pseudo.any():  # the clone of an empty pseudo set is the base model
            self._optimistic_model = self._model
            return Decisions.from_logits(base_logits, base_logits, pseudo)
        # 3. the clone, trained on D_t(R) plus the pseudo points with label 1 and weight W_t
        self._optimistic_model = self._optimistic_clone(X[pseudo])
        # 4. decide with the clone (all of the batch, only the pseudo points, or those and the
        # plausible rejects: decide_with)
        clone_logits = self._optimistic_model.logits(X)
        if self.decide_with != "clone":
            by_clone = pseudo
            if self.decide_with == "band":
                by_clone = pseudo | self._plausible_rejects(X, base_logits, screen_logits)
            clone_logits = torch.where(by_clone, clone_logits, base_logits)
        return Decisions.from_logits(base_logits, clone_logits, pseudo)

    def _pseudo_candidates(
        self, X: torch.Tensor, base_logits: torch.Tensor, screen_logits: torch.Tensor
    ) -> torch.Tensor:
        """The rows the coin may pseudo-label (step 2 before the coin): the plausible rejects,
        which the screen rejects too if ``screen_must_reject``, and within ``nu`` widths of the
        boundary if ``nu`` is set."""
        candidates = self._plausible_rejects(X, base_logits, screen_logits)
        if self.screen_must_reject:
            candidates &= screen_logits < 0
        if self.nu is not None:
            candidates &= base_logits + self.nu * self._width(X) >= 0
        return candidates

    def _plausible_rejects(
        self, X: torch.Tensor, base_logits: torch.Tensor, screen_logits: torch.Tensor
    ) -> torch.Tensor:
        """Base rejects within the margin on the screen's logits (the base model's without a
        screen), ``f_theta_t(x) < 0`` and ``f_screen(x) >= -kappa``; with ``margin_laplace``,
        ``(n p + 1) / (n + 2) >= sigmoid(-kappa)`` for ``p = sigmoid(f_screen(x))``, ``n`` by
        ``margin_count`` (``p = 0`` with ``margin_novelty``), or with ``margin_recurrence``
        ``p >= 1 / (c + 2)``; with ``margin_rejected`` an applicant rejected before (``c > 0``)
        within that margin on the plain count instead; every base reject before
        ``margin_after`` labels."""
        rejects = base_logits < 0
        if self.margin is None or self._buffer.n < self.margin_after:
            return rejects
        within = self._within_margin(X, screen_logits)
        if not self._counts_rejections:
            return rejects & within
        rejections = torch.tensor(
            [self._rejections.get(key, 0) for key in self._applicant_keys(X)],
            dtype=torch.float64,
        )
        p = torch.sigmoid(screen_logits.double())
        if self.margin_rejected is not None:
            again = _laplace_within(float(self._buffer.n), p, self.margin_rejected)
            within = torch.where(rejections > 0, again, within)
        if self.margin_recurrence:
            within = within | (p >= 1 / (rejections + 2))
        return rejects & within

    def _within_margin(self, X: torch.Tensor, screen_logits: torch.Tensor) -> torch.Tensor:
        """``f_screen(x) >= -kappa``, or Laplace's form of it (``margin_laplace``)."""
        assert self.margin is not None  # the caller's check
        if not self.margin_laplace:
            return screen_logits >= -self.margin
        n = self._label_counts(X)
        p = torch.zeros_like(screen_logits, dtype=torch.float64)
        if not self.margin_novelty:
            p = torch.sigmoid(screen_logits.double())
        return _laplace_within(n, p, self.margin)

    @staticmethod
    def _applicant_keys(X: torch.Tensor) -> np.ndarray:
        """Each row's applicant, a signed 64-bit hash of its key (:func:`row_keys`, ``-0.0``
        read as ``0.0``): the same in every process (Python's own hash of bytes is salted per
        process)."""
        return np.array(
            [
                int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little", signed=True)
                for key in row_keys(X.numpy())
            ],
            dtype=np.int64,
        )

    def _label_counts(self, X: torch.Tensor) -> float | torch.Tensor:
        """``n`` of Laplace's rule: the labels, or per row the labels like it, ``df / h(x)``
        (``margin_count``)."""
        if self._leverage_design is None:
            return float(self._buffer.n)
        leverage = self._leverage_design.leverage(self._margin_network, X)
        return self._leverage_design.degrees_of_freedom() / leverage

    def _width(self, X: torch.Tensor) -> torch.Tensor:
        """NeuralUCB's width ``w(x)`` of each row under the design ``Z``."""
        assert self._z_diag is not None
        return (self._model.logit_gradients_squared(X, 1 / self._z_diag) / self.hidden).sqrt()

    def _on_learn(self, X: torch.Tensor, y: torch.Tensor) -> None:
        labels = y.double()
        if self.loss_budget is not None:
            self._book_outcomes(X, labels)
        if self.l2_candidates > 1 and self._version > 0:
            # score each candidate on outcomes it has not been trained on (prequential)
            for k, net in enumerate(self._candidates):
                logits = net.logits(X).double()
                if self.l2_score == "log_loss":
                    loss = torch.nn.functional.binary_cross_entropy_with_logits(
                        logits, labels, reduction="sum"
                    )
                else:  # minus the reward of lending iff the candidate's logit is >= 0
                    loss = -((logits >= 0) * (2 * labels - 1)).sum()
                self._l2_loss[k] += loss
        if self._z_diag is not None:
            self._z_diag += self._model.squared_gradient_sum(X) / self.hidden
        if self._leverage_design is not None:
            self._leverage_design.add(self._margin_network, X)

    @property
    def _margin_network(self) -> MLP:
        """The network whose logits the margin is measured on: the screen, or the base model."""
        return self._model if self._screen is None else self._screen

    def _extra_state(self) -> dict[str, Any]:
        state: dict[str, Any] = {}
        if self._screen is not None:
            state["screen_theta"] = self._screen.theta.clone()
        if self._z_diag is not None:
            state["z_diag"] = self._z_diag.clone()
        if self._leverage_design is not None:
            state["leverage_design"] = self._leverage_design.state()
        if self._members:
            state["member_thetas"] = torch.stack([net.theta.clone() for net in self._members])
        if self.loss_budget is not None:
            state["loss_accounts"] = torch.tensor(
                [self._exploration_reward, self._other_reward], dtype=torch.float64
            )
        if self.l2_candidates > 1:
            state["l2_thetas"] = torch.stack([net.theta.clone() for net in self._candidates])
            state["l2_loss"] = self._l2_loss.clone()
            state["l2_selected"] = self._selected
        if self._counts_rejections:  # (applicant, rejections) pairs
            state["rejections"] = torch.tensor(list(self._rejections.items()), dtype=torch.int64)
        return state

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        if self._screen is not None:
            self._screen.theta.copy_(state["screen_theta"])
        if self._z_diag is not None:
            self._z_diag.copy_(state["z_diag"])
        if self._leverage_design is not None:
            self._leverage_design.load(state["leverage_design"])
        for member, theta in zip(self._members, state.get("member_thetas", []), strict=True):
            member.theta.copy_(theta)
        if self.loss_budget is not None:
            self._exploration_reward, self._other_reward = state["loss_accounts"].tolist()
        if self.l2_candidates > 1:
            for net, theta in zip(self._candidates, state["l2_thetas"], strict=True):
                net.theta.copy_(theta)
            self._l2_loss.copy_(state["l2_loss"])
            # the one selected at the last decide (outcomes since may have changed the scores)
            self._use(int(state["l2_selected"]))
            self._optimistic_model = self._model
        if self._counts_rejections:
            self._rejections = dict(state["rejections"].reshape(-1, 2).tolist())

    def _coin_probability(self, X: torch.Tensor, base_logits: torch.Tensor) -> float | np.ndarray:
        """``epsilon_j``, the probability of each applicant's coin (see ``coin``)."""
        if self.coin == "constant":
            return self.epsilon
        if self.coin == "decay":
            return self.epsilon / math.sqrt(max(self._n_batches, 1))
        if self.coin == "bootstrap":  # the share of members that would lend, or the floor
            return self._members_lend(X).double().mean(0).clamp_min(self.epsilon).numpy()
        gamma_t = self.gamma * math.sqrt(max(self._n_decided, 1))
        gap = (2 * torch.sigmoid(base_logits.double()) - 1).abs().numpy()
        return 1 / (2 + gamma_t * gap)

    def _optimistic_clone(self, pseudo_X: torch.Tensor) -> MLP:
        """Copy the base model and train the copy on ``D_t(R)`` plus ``(x, 1)`` for each pseudo
        point, weighted ``W_t``: the minimiser of ``L^C`` within the clone's step budget."""
        focus_rows, near, near_positive = self._focus(pseudo_X)
        weights = self._pseudo_weights(near, near_positive)
        clone = self._model.clone()
        weighted = self.weight_schedule == "theorem" or self.weight != 1.0
        steps = 8 * self.steps if self.clone_steps is None else self.clone_steps
        with self._buffer.staged(pseudo_X, 1.0, weights) as pseudo_rows:
            # pseudo_draws: the pseudo rows take a fixed number of slots (an empty D_t(R) has
            # no rows to draw the other slots from: then uniform over the pseudo rows)
            pin = self.pseudo_draws is not None and len(focus_rows) > 0
            self._clone_trainer.fit(
                clone,
                self._buffer.X,
                self._buffer.y,
                focus_rows if pin else np.concatenate([focus_rows, pseudo_rows]),
                steps,
                self._rng,
                weight=self._buffer.weight if weighted else None,
                # the proximal pull toward the base weights the clone was copied from
                anchor=None if self.clone_anchor is None else self._model.theta,
                anchor_weight=self.clone_anchor or 0.0,
                pinned=pseudo_rows if pin else None,
                pinned_draws=self.pseudo_draws or 0,
            )
        return clone

    def _focus(self, pseudo_X: torch.Tensor) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
        """Rows of ``D_t(R)`` and, per pseudo point, the labelled points and labelled positives
        within ``R`` of it (``A_t`` and ``D_t`` of the theorem)."""
        if self.radius is None or math.isinf(self.radius):
            k = len(pseudo_X)
            return (
                self._buffer.rows(),
                torch.full((k,), float(self._buffer.n)),
                torch.full((k,), float(self._buffer.n_positive)),
            )
        within = torch.cdist(self._buffer.labelled_X, pseudo_X) <= self.radius  # (n, k)
        rows = torch.nonzero(within.any(1)).flatten().numpy()
        near = within.sum(0).float()
        near_positive = (within * self._buffer.labelled_y[:, None]).sum(0)
        return rows, near, near_positive

    def _pseudo_weights(self, near: torch.Tensor, near_positive: torch.Tensor) -> torch.Tensor:
        if self.weight_schedule == "constant":
            return torch.full_like(near, self.weight)
        t = max(self._n_decided, 3)
        mu_tau = 1 / (1 + math.exp(-self.tau))
        floor = 4 * math.sqrt(t * math.log(6 * t**2 * math.log(t) / self.delta))
        balance = ((mu_tau / 2 + 0.25) * near - near_positive) / (0.75 - mu_tau / 2)
        return balance.clamp_min(floor)

    def decision_logits(self, X: np.ndarray | torch.Tensor) -> np.ndarray:
        """Logits of the model that decided the last batch (the clone, or the base model)."""
        return self._optimistic_model.logits(self._as_features(X)).numpy()


def _laplace_within(n: float | torch.Tensor, p: torch.Tensor, kappa: float) -> torch.Tensor:
    """Laplace's margin: ``(n p + 1) / (n + 2) >= sigmoid(-kappa)``, ``p`` the screen's
    probability (0 for novelty alone) and ``n`` the labels that count."""
    # sigmoid(-kappa) written with exp(-kappa) <= 1, which cannot overflow for any margin
    floor = math.exp(-kappa) / (1 + math.exp(-kappa))
    return torch.as_tensor((n * p + 1) / (n + 2) >= floor)
