gr::macros::constraint! {
    pub struct Kern;
    fields { K, A_ij, S_i, V^i }
    X = S_i S_i;
}

fn main() {}
