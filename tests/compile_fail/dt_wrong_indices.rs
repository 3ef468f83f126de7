gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    dt v_i = d_i phi;
}

fn main() {}
