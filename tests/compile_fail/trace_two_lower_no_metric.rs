gr::macros::constraint! {
    pub struct Kern;
    fields { K, A_ij, S_i, V^i }
    X = A_ii;
}

fn main() {}
