gr::macros::constraint! {
    pub struct Kern;
    fields { K, A_ij, S_i, V^i }
    X_i = V_i;
}

fn main() {}
