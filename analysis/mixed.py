"""Mixed models with crossed random intercepts, fitted as lme4 and lmerTest fit them.

- :func:`fit_glmm`: binomial (logit) GLMM, ``y ~ X + (1 | g1) + (1 | g2) ...``, by the Laplace
  approximation (lme4's ``glmer`` with ``nAGQ = 1``). For given SDs ``theta`` and fixed effects
  ``beta`` the spherical random effects ``u`` (b = theta u) are found by Newton's method on the
  penalised log likelihood; the Laplace deviance
  ``-2 log p(y | u*) + |u*|^2 + log det(I + Lambda Z' W Z Lambda)`` is then minimised over
  (theta, beta) jointly, as lme4's second stage does. The fixed effects' covariance is twice the
  inverse of the deviance's Hessian in (theta, beta) (finite differences), its beta block, as
  lme4's ``vcov`` gives it (an SD at 0 left out of the Hessian).
- :func:`fit_lmm`: linear mixed model by REML (lme4's ``lmer``), the relative SDs found on the
  profiled REML deviance; :func:`satterthwaite_t` and :func:`satterthwaite_f` give the
  Satterthwaite degrees of freedom of a contrast as lmerTest does: the variance of the contrast
  as a function of the variance parameters, its gradient and the covariance of those parameters
  (twice the inverse Hessian of the REML deviance), by finite differences.

The random-effects design is one indicator matrix per grouping factor; the models here are small
(hundreds of trials, tens of levels), so dense linear algebra on the q x q system is enough. The
fits run with one BLAS thread (threadpoolctl): for matrices this small, threads only wait on
each other, and on a busy machine a fit took ten times as long with two.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize, special, stats
from threadpoolctl import threadpool_limits

#: An SD at or below this counts as on the boundary (0): it is left out of the Hessian.
BOUNDARY_SD = 1e-4
#: Where an SD converged to 0, the fit is restarted with it at this value.
RESTART_SD = 0.5
#: The conditional mode's Newton iterations stop when every gradient entry is below this.
MODE_TOLERANCE = 1e-10
MODE_ITERATIONS = 100


class RandomEffectsDesign:
    """Z, the indicator columns of every grouping factor side by side, scaled per factor, kept as
    the factors' integer codes: its products are gathers and ``bincount`` sums. (Dense products of
    this size call multithreaded BLAS, which on a busy machine costs many times the arithmetic;
    scipy.sparse costs more in overhead than the products.)"""

    def __init__(self, groups: list[np.ndarray]) -> None:
        self.codes = [np.asarray(g, dtype=np.intp) for g in groups]
        self.levels = [int(g.max()) + 1 for g in self.codes]
        self.offsets = np.concatenate([[0], np.cumsum(self.levels)])
        self.columns = int(self.offsets[-1])
        self.factor_of_column = np.repeat(np.arange(len(groups)), self.levels)
        self.scale = np.ones(len(groups))

    def scaled(self, scale: np.ndarray) -> RandomEffectsDesign:
        """The same design with factor k's columns multiplied by ``scale[k]``."""
        other = copy.copy(self)
        other.scale = np.asarray(scale, dtype=float)
        return other

    def times(self, u: np.ndarray) -> np.ndarray:
        """Z u for a vector or a (columns x m) matrix."""
        return sum(s * u[o + g] for s, o, g in zip(self.scale, self.offsets, self.codes, strict=False))

    def transpose_times(self, a: np.ndarray) -> np.ndarray:
        """Z' a for a vector or an (n x m) matrix."""
        if a.ndim == 1:
            return np.concatenate([s * np.bincount(g, a, n) for s, g, n in zip(self.scale, self.codes, self.levels,
                                                                                 strict=True)])
        return np.column_stack([self.transpose_times(column) for column in a.T])

    def gram(self, weights: np.ndarray, right: RandomEffectsDesign | None = None) -> np.ndarray:
        """Z' diag(weights) Z (or Z' diag(weights) Z_right, Z_right the same design scaled otherwise), dense."""
        right_scale = self.scale if right is None else right.scale
        out = np.zeros((self.columns, self.columns))
        for k, (gk, nk) in enumerate(zip(self.codes, self.levels, strict=True)):
            for j, (gj, nj) in enumerate(zip(self.codes, self.levels, strict=True)):
                block = np.bincount(gk * nj + gj, weights, nk * nj).reshape(nk, nj)
                out[self.offsets[k]:self.offsets[k + 1], self.offsets[j]:self.offsets[j + 1]] = (
                    self.scale[k] * right_scale[j] * block)
        return out


@dataclass(frozen=True)
class MixedFit:
    """A fitted mixed model: fixed effects, their covariance, the random-intercept SDs and more."""

    beta: np.ndarray
    cov_beta: np.ndarray
    sds: np.ndarray  # per grouping factor, in the response's units (GLMM: log odds)
    residual_sd: float  # LMM only (NaN for the GLMM)
    deviance: float  # Laplace deviance (GLMM) or REML criterion (LMM)
    converged: bool
    #: For Satterthwaite (LMM): the variance parameters (SDs of the factors, then the residual SD)
    #: and the covariance of the fixed effects as a function of them.
    varpar: np.ndarray | None = None
    varpar_cov: np.ndarray | None = None
    cov_beta_of: object = None

    @property
    def se(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov_beta))


def _bernoulli_loglik(y: np.ndarray, eta: np.ndarray) -> float:
    return float(np.sum(y * eta - np.logaddexp(0.0, eta)))


def _mode(y: np.ndarray, offset: np.ndarray, zl: RandomEffectsDesign) -> np.ndarray:
    """The u maximising log p(y | offset + ZL u) - |u|^2 / 2: Newton with step halving from u = 0
    (so the Laplace deviance is a function of the parameters alone)."""

    def objective(u: np.ndarray) -> float:
        return -2 * _bernoulli_loglik(y, offset + zl.times(u)) + u @ u

    u = np.zeros(zl.columns)
    current = objective(u)
    for _ in range(MODE_ITERATIONS):
        mu = special.expit(offset + zl.times(u))
        gradient = zl.transpose_times(y - mu) - u
        if np.max(np.abs(gradient)) < MODE_TOLERANCE:
            break
        hessian = zl.gram(mu * (1 - mu)) + np.eye(len(u))
        step = linalg.solve(hessian, gradient, assume_a="pos")
        for _ in range(30):  # step halving: the penalised deviance never rises
            value = objective(u + step)
            if value <= current + 1e-12:
                break
            step /= 2
        u, current = u + step, value
    return u


def laplace_deviance(y: np.ndarray, x: np.ndarray, z: RandomEffectsDesign, theta: np.ndarray,
                     beta: np.ndarray) -> tuple[float, np.ndarray]:
    """The Laplace deviance ``-2 log p(y | u*) + |u*|^2 + log det H`` (H = I + Lambda Z'WZ Lambda at the
    conditional mode u*) and its gradient in (theta, beta).

    The gradient: the first two terms by the envelope theorem (u* minimises them), -2 (y - mu)'
    d eta / d param with u fixed; log det H through tr(H^-1 dH), where W moves with eta at the
    mode, d eta = d eta|u + ZL du*, du* = H^-1 (dZL' (y - mu) - ZL' W d eta|u) (implicit function
    of the mode's equation ZL'(y - mu) = u), and d w_i = mu_i (1 - mu_i) (1 - 2 mu_i) d eta_i."""
    zl = z.scaled(theta)
    offset = x @ beta
    u = _mode(y, offset, zl)
    eta = offset + zl.times(u)
    mu = special.expit(eta)
    w = mu * (1 - mu)
    factor = linalg.cho_factor(zl.gram(w) + np.eye(zl.columns), lower=True)
    deviance = -2 * _bernoulli_loglik(y, eta) + u @ u + 2 * float(np.sum(np.log(np.diag(factor[0]))))
    h_inverse = linalg.cho_solve(factor, np.eye(zl.columns))
    columns = [o + g for o, g in zip(z.offsets, z.codes, strict=False)]
    leverage = sum(zl.scale[k] * zl.scale[j] * h_inverse[columns[k], columns[j]]
                   for k in range(len(columns)) for j in range(len(columns)))
    dw = leverage * w * (1 - 2 * mu)  # d log det H / d eta_i
    residual = y - mu

    def through_mode(d_eta_fixed: np.ndarray, d_zl_residual: np.ndarray) -> np.ndarray:
        """d eta at the mode from d eta with u fixed (n x m) and dZL'(y - mu) (q x m)."""
        du = linalg.cho_solve(factor, d_zl_residual - zl.transpose_times(w[:, None] * d_eta_fixed))
        return d_eta_fixed + zl.times(du)

    d_eta_beta = through_mode(x, np.zeros((zl.columns, x.shape[1])))
    gradient_beta = -2 * x.T @ residual + d_eta_beta.T @ dw
    gradient_theta = []
    for k in range(len(theta)):
        unit = z.scaled(np.eye(len(theta))[k])
        d_eta_fixed = unit.times(u)
        d_eta = through_mode(d_eta_fixed[:, None], unit.transpose_times(residual)[:, None])[:, 0]
        trace = 2 * float(np.sum(h_inverse * unit.gram(w, zl).T))
        gradient_theta.append(-2 * residual @ d_eta_fixed + trace + dw @ d_eta)
    return deviance, np.concatenate([gradient_theta, gradient_beta])


@threadpool_limits.wrap(limits=1, user_api="blas")
def fit_glmm(y: np.ndarray, x: np.ndarray, groups: list[np.ndarray]) -> MixedFit:
    """Binomial-logit GLMM with a random intercept per grouping factor (integer codes), by Laplace:
    L-BFGS-B on the deviance and its gradient; the fixed effects' covariance from the Hessian by
    central differences of the gradient.

    The deviance is even in each SD (u -> -u), so the SDs are left free and their sizes taken; its
    gradient in an SD is 0 at 0 whatever the data, so an SD that ends at 0 is tried again from
    :data:`RESTART_SD` and the lower deviance kept."""
    y = np.asarray(y, dtype=float)
    z = RandomEffectsDesign(groups)
    factors, p = len(groups), x.shape[1]

    def deviance(params: np.ndarray) -> tuple[float, np.ndarray]:
        return laplace_deviance(y, x, z, params[:factors], params[factors:])

    def minimise(start: np.ndarray) -> optimize.OptimizeResult:
        result = optimize.minimize(deviance, start, jac=True, method="L-BFGS-B",
                                   options={"ftol": 1e-15, "gtol": 1e-9, "maxiter": 2000})
        result.x[:factors] = np.abs(result.x[:factors])
        return result

    glm = optimize.minimize(lambda b: -_bernoulli_loglik(y, x @ b), np.zeros(p),
                            jac=lambda b: -x.T @ (y - special.expit(x @ b)), method="BFGS")
    result = _away_from_zero_sd(minimise, minimise(np.concatenate([np.ones(factors), glm.x])), factors)
    params = result.x
    free = np.concatenate([params[:factors] > BOUNDARY_SD, np.ones(p, bool)])
    hessian = _jacobian(lambda v: deviance(_put(params, free, v))[1][free], params[free])
    cov = 2 * linalg.inv((hessian + hessian.T) / 2)[-p:, -p:]
    return MixedFit(params[factors:], cov, params[:factors], math.nan, float(result.fun), bool(result.success))


def _away_from_zero_sd(minimise, result, factors: int):
    """``result`` of ``minimise``, or a better optimum found from ``RESTART_SD``: an SD at 0 (one of
    the first ``factors`` parameters) is a stationary point whatever the data, so each SD the
    optimiser left there is tried again from away from it."""
    for k in range(factors):
        if result.x[k] <= BOUNDARY_SD:
            start = result.x.copy()
            start[k] = RESTART_SD
            again = minimise(start)
            result = again if again.fun < result.fun else result
    return result


def _jacobian(function, at: np.ndarray, relative: float = 1e-5) -> np.ndarray:
    """Central-difference Jacobian of a vector function (rows: outputs)."""
    steps = relative * np.maximum(np.abs(at), 1.0)
    columns = []
    for i in range(len(at)):
        e = np.zeros(len(at))
        e[i] = steps[i]
        columns.append((function(at + e) - function(at - e)) / (2 * steps[i]))
    return np.column_stack(columns)


def _put(params: np.ndarray, free: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = params.copy()
    out[free] = values
    return out


def _hessian(function, at: np.ndarray, relative: float = 1e-4) -> np.ndarray:
    """Central-difference Hessian of a scalar function."""
    n = len(at)
    steps = relative * np.maximum(np.abs(at), 1.0)
    hessian = np.empty((n, n))
    center = function(at)
    for i in range(n):
        for j in range(i, n):
            if i == j:
                e = np.zeros(n)
                e[i] = steps[i]
                hessian[i, i] = (function(at + e) - 2 * center + function(at - e)) / steps[i] ** 2
            else:
                ei, ej = np.zeros(n), np.zeros(n)
                ei[i], ej[j] = steps[i], steps[j]
                hessian[i, j] = hessian[j, i] = (
                    function(at + ei + ej) - function(at + ei - ej) - function(at - ei + ej) + function(at - ei - ej)
                ) / (4 * steps[i] * steps[j])
    return hessian


def _gradient(function, at: np.ndarray, relative: float = 1e-5) -> np.ndarray:
    """Central-difference gradient of a scalar function (:func:`_jacobian` of its one output)."""
    return _jacobian(lambda v: np.atleast_1d(function(v)), at, relative)[0]


@threadpool_limits.wrap(limits=1, user_api="blas")
def fit_lmm(y: np.ndarray, x: np.ndarray, groups: list[np.ndarray]) -> MixedFit:
    """Linear mixed model with a random intercept per grouping factor, by REML (lme4's profiled criterion)."""
    y = np.asarray(y, dtype=float)
    n, p = x.shape
    z = RandomEffectsDesign(groups)
    factors = len(groups)

    def solve(theta: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """REML criterion, beta, residual variance and (X' V0^-1 X)^-1 at relative SDs ``theta``."""
        zl = z.scaled(theta)
        m = linalg.cholesky(zl.gram(np.ones(n)) + np.eye(zl.columns), lower=True)

        def v0_inverse(a: np.ndarray) -> np.ndarray:  # (I + ZL L'Z')^-1 a by Woodbury
            return a - zl.times(linalg.cho_solve((m, True), zl.transpose_times(a)))

        vx, vy = v0_inverse(x), v0_inverse(y)
        xtvx = x.T @ vx
        beta = linalg.solve(xtvx, x.T @ vy, assume_a="pos")
        r = y - x @ beta
        rss = float(r @ v0_inverse(r))
        logdet_v0 = 2 * float(np.sum(np.log(np.diag(m))))
        logdet_xtvx = float(np.linalg.slogdet(xtvx)[1])
        criterion = logdet_v0 + logdet_xtvx + (n - p) * (1 + math.log(2 * math.pi * rss / (n - p)))
        return criterion, beta, rss / (n - p), linalg.inv(xtvx)

    def minimise(start: np.ndarray) -> optimize.OptimizeResult:
        """L-BFGS-B, polished by Nelder-Mead; the criterion is even in each relative SD, so they are
        left free and their sizes taken."""
        first = optimize.minimize(lambda t: solve(t)[0], start, method="L-BFGS-B",
                                  options={"ftol": 1e-15, "gtol": 1e-10})
        polished = optimize.minimize(lambda t: solve(t)[0], first.x, method="Nelder-Mead",
                                     options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 5000})
        best = polished if polished.fun < first.fun else first
        best.x = np.abs(best.x)
        best.success = bool(first.success or polished.success)
        return best

    best = _away_from_zero_sd(minimise, minimise(np.ones(factors)), factors)
    theta = best.x
    criterion, beta, sigma2, xtvx_inverse = solve(theta)
    sigma = math.sqrt(sigma2)

    def cov_beta_of(varpar: np.ndarray) -> np.ndarray:
        """(X' V^-1 X)^-1 with V = sigma^2 I + sum_k sd_k^2 Z_k Z_k' (varpar = sd_1.., sigma)."""
        return varpar[-1] ** 2 * solve(varpar[:-1] / varpar[-1])[3]

    def full_deviance(varpar: np.ndarray) -> float:
        """The REML deviance at variance parameters (SDs, then the residual SD), not profiled."""
        s = varpar[-1]
        zl = z.scaled(varpar[:-1] / s)
        m = linalg.cholesky(zl.gram(np.ones(n)) + np.eye(zl.columns), lower=True)

        def v0_inverse(a: np.ndarray) -> np.ndarray:
            return a - zl.times(linalg.cho_solve((m, True), zl.transpose_times(a)))

        vx = v0_inverse(x)
        xtvx = x.T @ vx
        b = linalg.solve(xtvx, x.T @ v0_inverse(y), assume_a="pos")
        r = y - x @ b
        logdet_v = n * math.log(s**2) + 2 * float(np.sum(np.log(np.diag(m))))
        logdet_xtvx = float(np.linalg.slogdet(xtvx / s**2)[1])
        return logdet_v + logdet_xtvx + float(r @ v0_inverse(r)) / s**2 + (n - p) * math.log(2 * math.pi)

    varpar = np.concatenate([theta * sigma, [sigma]])
    interior = np.concatenate([theta > BOUNDARY_SD, [True]])
    hessian = _hessian(lambda v: full_deviance(_put(varpar, interior, v)), varpar[interior])
    varpar_cov = np.zeros((len(varpar), len(varpar)))
    varpar_cov[np.ix_(interior, interior)] = 2 * linalg.inv(hessian)
    return MixedFit(beta, sigma2 * xtvx_inverse, theta * sigma, sigma, float(criterion), bool(best.success),
                    varpar, varpar_cov, cov_beta_of)


@threadpool_limits.wrap(limits=1, user_api="blas")
def satterthwaite_t(fit: MixedFit, contrast: np.ndarray) -> tuple[float, float, float]:
    """Estimate, SE and Satterthwaite df of ``contrast @ beta`` (lmerTest's ``contest1D``)."""
    contrast = np.asarray(contrast, dtype=float)
    variance = float(contrast @ fit.cov_beta @ contrast)
    free = np.diag(fit.varpar_cov) > 0
    gradient = np.zeros(len(fit.varpar))
    gradient[free] = _gradient(lambda v: float(contrast @ fit.cov_beta_of(_put(fit.varpar, free, v)) @ contrast),
                               fit.varpar[free])
    dof = 2 * variance**2 / float(gradient @ fit.varpar_cov @ gradient)
    return float(contrast @ fit.beta), math.sqrt(variance), dof


def satterthwaite_f(fit: MixedFit, contrasts: np.ndarray) -> tuple[float, float, float]:
    """F, numerator and Satterthwaite denominator df of the hypothesis ``contrasts @ beta = 0``
    (lmerTest's ``contestMD``: one df per eigen-direction of the contrasts' covariance)."""
    contrasts = np.atleast_2d(np.asarray(contrasts, dtype=float))
    covariance = contrasts @ fit.cov_beta @ contrasts.T
    values, vectors = linalg.eigh(covariance)
    keep = values > 1e-10 * values.max()
    values, vectors = values[keep], vectors[:, keep]
    q = len(values)
    rotated = vectors.T @ contrasts
    estimates = rotated @ fit.beta
    f = float(np.sum(estimates**2 / values)) / q
    dofs = np.array([satterthwaite_t(fit, row)[2] for row in rotated])
    if q == 1 or np.all(np.abs(dofs - dofs.mean()) < 1e-8):
        denominator = float(dofs.mean())
    elif np.any(dofs <= 2):
        denominator = 2.0
    else:
        expected = float(np.sum(dofs / (dofs - 2)))
        denominator = 2 * expected / (expected - q)
    return f, float(q), denominator


def wald_chi2(fit: MixedFit, contrasts: np.ndarray) -> tuple[float, int, float]:
    """Wald chi-square, df and p of ``contrasts @ beta = 0`` (a GLMM's fixed effects)."""
    contrasts = np.atleast_2d(np.asarray(contrasts, dtype=float))
    estimate = contrasts @ fit.beta
    chi2 = float(estimate @ linalg.solve(contrasts @ fit.cov_beta @ contrasts.T, estimate))
    dof = contrasts.shape[0]
    return chi2, dof, float(stats.chi2.sf(chi2, dof))
