"""The experiments behind the paper's figures and the analyses beyond it, as modules shipped with the
package: ``python -m mpajax.experiments.NAME`` (or the thin script experiments/NAME.py of a checkout)
runs one; ``mpajax reproduce`` runs them all, also from an installed wheel.

fig6, fig10: the bifurcation maps (paper Figs. 6, 10); stability: the phi = 0 stability map;
boundaries: the stability boundaries located by gradient; lyapunov: the largest Lyapunov exponent map;
continuation: the anti-phase orbit continued in sigma.
"""
