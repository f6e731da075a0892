"""lzbench.report"""
