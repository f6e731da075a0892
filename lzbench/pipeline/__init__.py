"""lzbench.pipeline"""
