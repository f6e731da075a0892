"""lzbench.sim"""
