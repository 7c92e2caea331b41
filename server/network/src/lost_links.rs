//! Which of the χ² gate's rejections cut a group off from the world.
//!
//! A group without an estimate was either never linked to the world by anything the frame saw
//! (nothing saw it, or only things that are themselves unlinked), or it was linked, and the gate
//! rejected the observation(s) that linked it. The second must not look like the first: a cab
//! whose only benchmark tag failed the gate is not "unobserved", the solve refused what it saw,
//! and the operator needs the tag and its χ² to know why (a dirty, bent or moved benchmark; a
//! corner error model that is too confident).
//!
//! The graph: vertices are rigid groups; the observations the gate kept (inliers, and those
//! left unused because their groups were cut off) and the constraints with a covariance join
//! groups into components; the rejected observations are edges between components. A rejection
//! is blamed for a group's loss if it lies on some simple path, in that graph of components,
//! from the world's component to the group's — i.e. had the gate kept the rejections of that
//! path, the group would have been linked. A rejection between two groups that stayed linked
//! (one of several tags of a board), or on a branch that leads elsewhere, is not blamed.

use std::collections::BTreeMap;

use crate::bundle_adjustment::{ObservationStatus, Rejection};
use crate::graph::Network;
use crate::observation::Resolved;

/// Beyond this many steps of the path search (a frame with very many rejections between very
/// many groups, never met in practice) every rejection joined to both components is blamed.
const SEARCH_BUDGET: usize = 100_000;

/// Per node index: the indices into `rejected` that cut the node's group off from the world
/// (empty for nodes whose group is posed or that nothing linked to the world).
pub(crate) fn cut_off(
    net: &Network,
    obs: &[Resolved],
    status: &[ObservationStatus],
    rejected: &[Rejection],
    posed: impl Fn(usize) -> bool,
) -> Vec<Vec<usize>> {
    let n = net.node_count();
    let mut components = Components::new(n);
    for (o, s) in obs.iter().zip(status) {
        if *s != ObservationStatus::Rejected {
            components.join(net.root_of(o.camera), net.root_of(o.marker));
        }
    }
    for c in net.constraints().iter().filter(|c| c.covariance.is_some()) {
        components.join(net.root_of(c.a.index()), net.root_of(c.b.index()));
    }
    // Rejected observations between different components, parallel ones together.
    let mut links: BTreeMap<(usize, usize), Vec<usize>> = BTreeMap::new();
    for (k, r) in rejected.iter().enumerate() {
        let a = components.of(net.root_of(r.camera.index()));
        let b = components.of(net.root_of(r.marker.index()));
        if a != b {
            links.entry((a.min(b), a.max(b))).or_default().push(k);
        }
    }
    let links: Vec<((usize, usize), Vec<usize>)> = links.into_iter().collect();
    let world = components.of(0);
    let mut by_component: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    (0..n)
        .map(|i| {
            let target = components.of(net.root_of(i));
            if posed(i) || target == world || links.is_empty() {
                return Vec::new();
            }
            by_component
                .entry(target)
                .or_insert_with(|| blamed(&links, world, target))
                .clone()
        })
        .collect()
}

/// The rejections on any simple path from `from` to `to` over `links`, sorted.
fn blamed(links: &[((usize, usize), Vec<usize>)], from: usize, to: usize) -> Vec<usize> {
    let mut on_path = vec![false; links.len()];
    let mut search = PathSearch {
        links,
        to,
        visited: vec![from],
        path: Vec::new(),
        on_path: &mut on_path,
        steps: 0,
    };
    search.walk(from);
    let exhausted = search.steps > SEARCH_BUDGET;
    let mut out: Vec<usize> = links
        .iter()
        .zip(&on_path)
        .filter(|(_, on)| **on || exhausted)
        .flat_map(|(l, _)| l.1.iter().copied())
        .collect();
    out.sort_unstable();
    out
}

/// Depth-first enumeration of simple paths, marking the links of every path that arrives.
struct PathSearch<'a> {
    links: &'a [((usize, usize), Vec<usize>)],
    to: usize,
    visited: Vec<usize>,
    path: Vec<usize>,
    on_path: &'a mut [bool],
    steps: usize,
}

impl PathSearch<'_> {
    fn walk(&mut self, at: usize) {
        for (l, ((a, b), _)) in self.links.iter().enumerate() {
            self.steps += 1;
            if self.steps > SEARCH_BUDGET {
                return;
            }
            let next = match at {
                x if x == *a => *b,
                x if x == *b => *a,
                _ => continue,
            };
            if self.visited.contains(&next) {
                continue;
            }
            self.path.push(l);
            if next == self.to {
                for &p in &self.path {
                    self.on_path[p] = true;
                }
            } else {
                self.visited.push(next);
                self.walk(next);
                self.visited.pop();
            }
            self.path.pop();
        }
    }
}

/// Union–find over node indices.
struct Components {
    parent: Vec<usize>,
}

impl Components {
    fn new(n: usize) -> Self {
        Components {
            parent: (0..n).collect(),
        }
    }

    fn of(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }

    fn join(&mut self, a: usize, b: usize) {
        let (a, b) = (self.of(a), self.of(b));
        self.parent[a.max(b)] = a.min(b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn links(list: &[(usize, usize)]) -> Vec<((usize, usize), Vec<usize>)> {
        list.iter()
            .enumerate()
            .map(|(k, &(a, b))| ((a, b), vec![k]))
            .collect()
    }

    #[test]
    fn only_rejections_on_a_path_to_the_group_are_blamed() {
        // 0 — 1 — 2, and a branch 0 — 3: the group in 2 was cut off by links 0 and 1 only.
        let l = links(&[(0, 1), (1, 2), (0, 3)]);
        assert_eq!(blamed(&l, 0, 2), vec![0, 1]);
        assert_eq!(blamed(&l, 0, 3), vec![2]);
        // A loop: both ways round are paths; a dead end off the loop is not.
        let l = links(&[(0, 1), (1, 2), (0, 2), (2, 4)]);
        assert_eq!(blamed(&l, 0, 1), vec![0, 1, 2]);
        // Not linked at all.
        assert_eq!(blamed(&links(&[(1, 2)]), 0, 2), Vec::<usize>::new());
    }

    #[test]
    fn components_join_transitively() {
        let mut c = Components::new(5);
        c.join(3, 4);
        c.join(4, 1);
        assert_eq!(c.of(3), c.of(1));
        assert_ne!(c.of(0), c.of(1));
    }
}
