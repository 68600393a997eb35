//! Adam with L2 weight decay (PyTorch's `Adam(weight_decay=…)`, which EgoNN uses): the decay is
//! added to the gradient before the moments, unlike candle's decoupled `AdamW`. Written here also
//! because the trainer must checkpoint the moments, which candle's optimiser keeps private.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use std::collections::HashMap;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        }
    }
}

/// Parameters by name, in name order (so that every run visits them in the same order).
pub struct Adam {
    pub params: AdamParams,
    pub step_t: u64,
    vars: Vec<(String, Var)>,
    moments: HashMap<String, (Tensor, Tensor)>,
}

impl Adam {
    pub fn new(mut vars: Vec<(String, Var)>, params: AdamParams) -> Result<Self> {
        vars.retain(|(_, v)| v.dtype().is_float());
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let mut moments = HashMap::new();
        for (n, v) in &vars {
            moments.insert(n.clone(), (v.zeros_like()?, v.zeros_like()?));
        }
        Ok(Self {
            params,
            step_t: 0,
            vars,
            moments,
        })
    }

    /// One update of every variable that has a gradient (others, e.g. batch-norm running
    /// statistics, are left alone).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let p = self.params;
        let bc1 = 1.0 - p.beta1.powi(self.step_t as i32);
        let bc2 = 1.0 - p.beta2.powi(self.step_t as i32);
        for (name, var) in &self.vars {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Everything detached: the moments live across steps, and a tracked `g` or `θ`
            // would chain each step's whole autograd graph (activations included) onto them,
            // growing memory by the size of a training step every step.
            let theta = var.as_tensor().detach();
            let g = (g.detach() + (&theta * p.weight_decay)?)?;
            let (m, v) = &self.moments[name];
            let m = ((m * p.beta1)? + (&g * (1.0 - p.beta1))?)?;
            let v = ((v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let denom = ((&v / bc2)?.sqrt()? + p.eps)?;
            let upd = ((&m / bc1)? / denom)?;
            var.set(&(&theta - (upd * p.lr)?)?)?;
            self.moments.insert(name.clone(), (m, v));
        }
        Ok(())
    }

    /// Moments as named tensors (`m.<var>`, `v.<var>`) for a checkpoint.
    pub fn state(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (n, (m, v)) in &self.moments {
            out.insert(format!("m.{n}"), m.clone());
            out.insert(format!("v.{n}"), v.clone());
        }
        out
    }

    /// Restores moments written by [`Adam::state`]; every variable must be present.
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>, step_t: u64) -> Result<()> {
        for (n, _) in &self.vars {
            let (Some(m), Some(v)) = (state.get(&format!("m.{n}")), state.get(&format!("v.{n}")))
            else {
                candle_core::bail!("optimiser state has no moments for {n}");
            };
            self.moments.insert(n.clone(), (m.clone(), v.clone()));
        }
        self.step_t = step_t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_hand_computed_first_steps() {
        // One scalar θ = 1, loss = θ² (g = 2θ), lr 0.1, wd 0.5: g' = 2θ + 0.5θ = 2.5.
        // Step 1: m̂ = g', v̂ = g'² → θ ← θ − lr·g'/(|g'| + ε) = 0.9.
        let var = Var::new(&[1.0f64], &Device::Cpu).unwrap();
        let params = AdamParams {
            lr: 0.1,
            weight_decay: 0.5,
            ..Default::default()
        };
        let mut opt = Adam::new(vec![("w".into(), var.clone())], params).unwrap();
        let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let t1 = var.as_tensor().to_vec1::<f64>().unwrap()[0];
        assert!((t1 - 0.9).abs() < 1e-7, "{t1}");
        // Step 2 by the formulas.
        let g1 = 2.5;
        let g2 = 2.5 * t1;
        let m = 0.9 * 0.1 * g1 + 0.1 * g2;
        let v = 0.999 * 0.001 * g1 * g1 + 0.001 * g2 * g2;
        let want = t1 - 0.1 * (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64.powi(2))).sqrt() + 1e-8);
        let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        let t2 = var.as_tensor().to_vec1::<f64>().unwrap()[0];
        assert!((t2 - want).abs() < 1e-9);
        // A restored state continues identically.
        let var2 = Var::new(&[t2], &Device::Cpu).unwrap();
        let mut opt2 = Adam::new(vec![("w".into(), var2.clone())], params).unwrap();
        opt2.load_state(&opt.state(), opt.step_t).unwrap();
        for (o, x) in [(&mut opt, &var), (&mut opt2, &var2)] {
            let loss = x.as_tensor().sqr().unwrap().sum_all().unwrap();
            o.step(&loss.backward().unwrap()).unwrap();
        }
        assert_eq!(
            var.as_tensor().to_vec1::<f64>().unwrap(),
            var2.as_tensor().to_vec1::<f64>().unwrap()
        );
    }
}
